"""``uav-synth label-dataset``: a synthetic dataset's tracks as annotations in a label style.

The annotation writer of ``project-flights`` applied to a dataset of ``uav-synth generate``,
so that synthetic stress sets (held labels, slow motion, ...) are scored by ``uav-predict
evaluate --annotations OUT`` like real annotations (see docs/LABEL_STYLES.md).

Example::

    uav-synth label-dataset data/synth_val --out data/val_held --style held --seed 0
"""

from __future__ import annotations

import argparse
from pathlib import Path

from uav_common.limits import check_seed
from uav_common.output_checks import check_output_folder
from uav_synth.commands.project_flights import add_label_options
from uav_synth.dataset import load_dataset
from uav_synth.dataset_labels import label_dataset
from uav_synth.labelled_sequences import LABELS_OUTPUT, SENSORS, write_annotations


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('dataset', type=Path, help='dataset folder (uav-synth generate)')
    add_label_options(parser)
    parser.add_argument('--sensor', choices=tuple(SENSORS), default=None,
                        help='write for this preset image (ir 640x512, eo 1920x1080); default: '
                             'the preset closest in size to the dataset camera. Pixels are '
                             'kept; tracks that leave the preset image are skipped')


def run(args: argparse.Namespace) -> int:
    check_seed(args.seed)
    check_output_folder(args.out, LABELS_OUTPUT, overwrite=args.overwrite)
    dataset = load_dataset(args.dataset)
    sequences, record = label_dataset(dataset, style=args.style, seed=args.seed,
                                      sensor=args.sensor, drone_size_m=args.drone_size_m)
    write_annotations(args.out, sequences, sensor=record['sensor'], record=record,
                      overwrite=args.overwrite)
    skipped = len(record['skipped_indices'])
    print(f'wrote {len(sequences)} sequences (style {args.style}, {record["sensor"]}) to '
          f'{args.out}' + (f'; {skipped} tracks outside the image skipped' if skipped else ''))
    return 0
