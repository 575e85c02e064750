"""``uav-predict ratios``: arguments of :func:`uav_predict.analysis.ratios.ratio_table`."""

from __future__ import annotations

import argparse
from pathlib import Path

from uav_predict.analysis.ratios import ratio_table


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('dirs', nargs='+', type=Path, metavar='OUT_DIR',
                        help='uav-predict evaluate --out folder, or its metrics.csv')
    parser.add_argument('--model', default='rnn_mdn',
                        help='predictor whose FDE is divided (default %(default)s)')
    parser.add_argument('--reference', default='kalman_cv',
                        help='predictor it is divided by (default %(default)s)')


def run(args: argparse.Namespace) -> int:
    for line in ratio_table(args.dirs, model=args.model, reference=args.reference):
        print(line)
    return 0
