"""The ``uav-synth`` command line: its subcommands, dispatched by :mod:`uav_common.cli`."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from uav_common.cli import dispatch

SUBCOMMANDS = {
    'generate': ('uav_synth.commands.generate', 'generate a synthetic trajectory dataset'),
    'export-bag': ('uav_synth.commands.export_bag', 'write a dataset as a rosbag2 (mcap)'),
    'plot': ('uav_synth.commands.plot', 'draw 3D and image-space pictures of a dataset'),
    'flight-report': ('uav_synth.commands.flight_report',
                      'tracking error of PD-controlled flights'),
    'project-flights': ('uav_synth.commands.project_flights', 'real flight logs as annotations'),
    'label-dataset': ('uav_synth.commands.label_dataset', 'a dataset as annotations in a style'),
}


def main(argv: Sequence[str] | None = None) -> int:
    return dispatch(argv, SUBCOMMANDS, 'uav-synth')


if __name__ == '__main__':
    sys.exit(main())
