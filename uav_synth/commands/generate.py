"""``uav-synth generate``: write a synthetic trajectory dataset (see docs/DATASET_FORMAT.md).

Example::

    uav-synth generate --count 1000 --seed 0 --out data/synth --workers 2
    uav-synth generate --count 1000 --seed 0 --out data/synth --config my.yaml --overwrite
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from uav_common.configuration import load_yaml, require, to_mapping
from uav_common.limits import check_seed, usable_cores
from uav_common.output_checks import check_output_folder
from uav_synth.dataset import DATASET_OUTPUT, write_dataset
from uav_synth.pipeline import SynthConfig, generate
from uav_synth.pipeline.budget import OutputBudget


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--count', type=int, required=True,
                        help='number of accepted trajectories to write')
    parser.add_argument('--seed', type=int, default=0,
                        help='run seed, 0 to 2**63 - 1 (default 0)')
    parser.add_argument('--out', type=Path, required=True, help='dataset folder to create')
    parser.add_argument('--config', type=Path, default=None,
                        help='generator config YAML (default: the values of '
                             "config/defaults/synth.yaml, built into the code; the paper's "
                             'settings: config/paper/synth.yaml)')
    parser.add_argument('--workers', type=int, default=usable_cores(),
                        help='worker processes (default: all usable cores; never more than '
                             'those cores or --count); does not change the output')
    parser.add_argument('--overwrite', action='store_true',
                        help='replace an existing output folder')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    parser.add_argument('--flight', choices=('plan', 'pd'), default=None,
                        help='plan: store the planned trajectories (paper); pd: fly them with '
                             'the PD-controlled quadrotor and store the flights and the plans '
                             '(overrides flight in the config file)')


def run(args: argparse.Namespace) -> int:
    require(args.count >= 1, '--count', args.count, 'an integer >= 1 (an empty dataset is '
            'of no use)')
    require(args.workers >= 1, '--workers', args.workers, 'an integer >= 1')
    check_seed(args.seed)
    config = load_yaml(SynthConfig, args.config) if args.config else SynthConfig()
    if args.flight is not None:
        config = dataclasses.replace(config, flight=args.flight)
    # Fail before the (possibly long) generation, not after it.
    check_output_folder(args.out, DATASET_OUTPUT, overwrite=args.overwrite)
    # The count must fit the disk under --out and the memory (checked before and during the
    # run), or the run would fail only after filling them.
    result = generate(config, args.count, args.seed, workers=args.workers,
                      progress=not args.no_progress, budget=OutputBudget.for_output(args.out))
    write_dataset(args.out, result.records, to_mapping(config),
                  metadata=result.metadata(args.seed), overwrite=args.overwrite)
    rejected = result.candidates - len(result.records)
    print(f'wrote {len(result.records)} trajectories to {args.out} '
          f'({result.candidates} candidates, {rejected} rejected)')
    for reason, n in sorted(result.rejections.items(), key=lambda kv: -kv[1]):
        print(f'  rejected {reason}: {n}')
    for failure in result.solver_failures[:3]:
        print(f'  solver failure: {failure}')
    return 0
