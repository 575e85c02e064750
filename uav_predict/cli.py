"""The ``uav-predict`` command line: one subcommand per module (see :mod:`uav_synth.cli`)."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from uav_predict.errors import UavPredictError
from uav_synth.cli import dispatch
from uav_synth.errors import UavSynthError

SUBCOMMANDS = {
    'train': ('uav_predict.training', 'train the LSTM-MDN on a synthetic dataset'),
    'evaluate': ('uav_predict.evaluation', 'score every predictor on real annotations'),
    'diversity': ('uav_predict.diversity', 'alignment + prototype analysis of trajectories'),
    'convert-anti-uav': ('uav_predict.bag_convert', 'Anti-UAV annotations to rosbag2 (mcap)'),
}


def main(argv: Sequence[str] | None = None) -> int:
    return dispatch(argv, SUBCOMMANDS, 'uav-predict', (UavPredictError, UavSynthError))


if __name__ == '__main__':
    sys.exit(main())
