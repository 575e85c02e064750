"""``uav-predict diversity``: the arguments of :mod:`uav_predict.analysis.diversity`."""

from __future__ import annotations

import argparse
from pathlib import Path

from uav_common.limits import check_seed
from uav_predict.analysis.diversity import write_diversity
from uav_predict.analysis.prototypes import PrototypeConfig


def configure_parser(parser: argparse.ArgumentParser) -> None:
    defaults = PrototypeConfig()
    parser.add_argument('--data', type=Path, action='append', required=True,
                        help='uav_synth dataset folder, or Anti-UAV annotation file/folder; '
                             'repeat to compare (the first is the reference)')
    parser.add_argument('--name', action='append', default=None,
                        help='display name per --data, in the same order (default: the '
                             'folder or file name)')
    parser.add_argument('--out', type=Path, required=True, help='output folder')
    parser.add_argument('--prototypes', type=int, default=defaults.prototypes,
                        help='number of prototypes (default %(default)s)')
    parser.add_argument('--length', type=int, default=defaults.length,
                        help='frames per sub-sequence (default %(default)s)')
    parser.add_argument('--stride', type=int, default=defaults.stride,
                        help='frames between sub-sequence starts (default %(default)s)')
    parser.add_argument('--scale', choices=('path_length', 'chord', 'none'),
                        default=defaults.scale, help='scale normalisation (default %(default)s)')
    parser.add_argument('--min-scale-px', type=float, default=defaults.min_scale_px,
                        help='lower clamp of the scale, px (default %(default)s)')
    parser.add_argument('--fit-on', default='union',
                        help='with several inputs: fit the shared prototypes on "union" '
                             '(default) or on the input with this name')
    parser.add_argument('--seed', type=int, default=0,
                        help='random seed, 0 to 2**63 - 1 (default 0)')
    parser.add_argument('--augment', type=Path, default=None, metavar='TRAIN_CONFIG',
                        help='apply the augment: section of this training config to synthetic '
                             'inputs (label artefacts as in training), per --length frames')


def run(args: argparse.Namespace) -> int:
    check_seed(args.seed)
    config = PrototypeConfig(length=args.length, stride=args.stride, prototypes=args.prototypes,
                             scale=args.scale, min_scale_px=args.min_scale_px)
    for line in write_diversity(args.data, args.out, config=config, names=args.name,
                                fit_on=args.fit_on, seed=args.seed, augment=args.augment):
        print(line)
    return 0
