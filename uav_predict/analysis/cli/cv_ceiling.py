"""``uav-predict cv-ceiling``: the arguments of :mod:`uav_predict.analysis.cv_ceiling`."""

from __future__ import annotations

import argparse

from uav_predict.analysis.cv_ceiling import HORIZONS, ceiling_report


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('data', nargs='+',
                        help='Anti-UAV annotation file or folder, or uav_synth dataset folder')
    parser.add_argument('--subset', choices=('clean', 'all'), default='clean',
                        help='windows searched and scored (default %(default)s)')
    parser.add_argument('--horizon', type=int, choices=HORIZONS, default=12,
                        help='horizon the best setting of each family is chosen at')
    parser.add_argument('--folds', type=int, default=5,
                        help='cross-validation folds of the linear-map ceiling (>= 2)')


def run(args: argparse.Namespace) -> int:
    for path in args.data:
        for line in ceiling_report(path, subset=args.subset, horizon=args.horizon,
                                   folds=args.folds):
            print(line)
    return 0
