"""``uav-predict persistence``: arguments of :mod:`uav_predict.analysis.persistence`."""

from __future__ import annotations

import argparse
from pathlib import Path

from uav_common.output_checks import check_output_file
from uav_predict.analysis.persistence import persistence_report


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('data', nargs='+',
                        help='Anti-UAV annotation file or folder, or uav_synth dataset folder')
    parser.add_argument('--horizon', type=int, default=12,
                        help='future frame the forecast is compared at (default %(default)s)')
    parser.add_argument('--plot', type=Path,
                        help='write the per-sequence and image-position figure here (PNG)')


def run(args: argparse.Namespace) -> int:
    if args.plot:  # before any data is read: a bad --plot fails at once
        check_output_file(args.plot, '--plot')
    reports = []
    for path in args.data:
        reports.append(persistence_report(path, args.horizon))
        print('\n'.join(reports[-1].lines))
    if args.plot:
        from uav_predict.analysis.plots import plot_persistence  # matplotlib only for --plot

        plot_persistence(reports, args.plot)
        print(f'wrote {args.plot}')
    return 0
