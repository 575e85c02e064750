"""``uav-predict ratio-ci``: arguments of :mod:`uav_predict.analysis.ratio_ci`."""

from __future__ import annotations

import argparse

from uav_common.limits import check_seed
from uav_predict.analysis.ratio_ci import BootstrapConfig, build_pair, ratio_report


def configure_parser(parser: argparse.ArgumentParser) -> None:
    defaults = BootstrapConfig()
    parser.add_argument('data', nargs='+',
                        help='Anti-UAV annotation file or folder, or uav_synth dataset folder')
    parser.add_argument('--model', help='model folder for rnn_mdn (default: the shipped one)')
    parser.add_argument('--models', default='rnn_mdn,kalman_cv',
                        help='two predictors: the one compared, then the reference '
                             '(default %(default)s)')
    parser.add_argument('--reference-model',
                        help='model folder for the reference (default: that of --model)')
    parser.add_argument('--block', type=int, default=defaults.block,
                        help='windows per bootstrap block (0: whole sequences; default '
                             '%(default)s)')
    parser.add_argument('--draws', type=int, default=defaults.draws,
                        help='bootstrap draws (default %(default)s)')
    parser.add_argument('--seed', type=int, default=defaults.seed,
                        help='seed of the resampling, 0 to 2**63 - 1 (default %(default)s)')


def run(args: argparse.Namespace) -> int:
    check_seed(args.seed)
    config = BootstrapConfig(block=args.block, draws=args.draws, seed=args.seed)
    names, predictors = build_pair(args.models, args.model, args.reference_model)
    for path in args.data:
        for line in ratio_report(path, names, predictors, config):
            print(line)
    return 0
