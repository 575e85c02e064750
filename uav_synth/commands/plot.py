"""``uav-synth plot``: arguments of :func:`uav_synth.plotting.plot_dataset`."""

from __future__ import annotations

import argparse
from pathlib import Path

from uav_common.configuration import require
from uav_common.output_checks import check_writable_folder
from uav_synth.dataset import load_dataset
from uav_synth.plotting import plot_dataset


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('dataset', type=Path, help='dataset folder (uav-synth generate)')
    parser.add_argument('--out', type=Path, required=True, help='folder for the PNGs')
    parser.add_argument('--count-3d', type=int, default=4,
                        help='trajectories in the 3D view (default %(default)s)')
    parser.add_argument('--count-image', type=int, default=100,
                        help='tracks in the image view (default %(default)s)')


def run(args: argparse.Namespace) -> int:
    require(args.count_3d >= 1, '--count-3d', args.count_3d, 'a positive integer')
    require(args.count_image >= 1, '--count-image', args.count_image, 'a positive integer')
    check_writable_folder(args.out)  # before the dataset is read: a bad --out fails at once
    dataset = load_dataset(args.dataset)
    paths = plot_dataset(dataset, args.out, count_3d=args.count_3d,
                         count_image=args.count_image)
    if not paths:
        print(f'{args.dataset} holds no trajectories; nothing drawn')
    for path in paths:
        print(path)
    return 0
