"""``uav-predict train``: arguments of :func:`uav_predict.training.loop.train` and
:func:`uav_predict.training.ensemble.train_ensemble`.

``uav-predict train --data SYNTH_DIR --out MODEL_DIR [--config FILE.yaml]
[--seed S | --seeds S1,S2,... [--workers N]] [--epochs E] [--resume]``
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from uav_common.configuration import from_mapping, require
from uav_common.limits import check_seed
from uav_common.output_checks import check_writable_folder
from uav_predict.checkpoint import read_checkpoint
from uav_predict.data.synthetic import tracks_from_dataset
from uav_predict.errors import UavPredictError
from uav_predict.predictors.rnn_mdn import ENSEMBLE_FILE
from uav_predict.training.config import RunConfig, load_run_config, with_overrides
from uav_predict.training.ensemble import train_ensemble
from uav_predict.training.loop import train
from uav_predict.training.record import BEST_FILE, member_name, portable_path, portable_text
from uav_predict.training.resume import resume_source


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``uav-predict train``."""
    parser.add_argument('--data', required=True, type=Path, help='synthetic dataset folder')
    parser.add_argument('--out', required=True, type=Path, help='MODEL_DIR to write')
    parser.add_argument('--config', type=Path, help='YAML with model/augment/train sections '
                        '(default: the built-in defaults, the shipped recipe of '
                        'config/defaults/train.yaml)')
    seeds = parser.add_mutually_exclusive_group()
    seeds.add_argument('--seed', type=int, help='overrides train.seed (0 to 2**63 - 1)')
    seeds.add_argument('--seeds', type=_seed_list, metavar='S1,S2,...',
                       help='train an ensemble: one member per seed in OUT/seed<S>/, then '
                       'OUT/ensemble.yaml')
    parser.add_argument('--workers', type=int, default=1,
                        help='with --seeds: members trained at the same time, one process '
                        'each (default 1; never more than the usable cores or the seeds)')
    parser.add_argument('--epochs', type=int, help='overrides train.epochs')
    parser.add_argument('--resume', action='store_true',
                        help='continue the run in --out from its last.pt')


def _seed_list(text: str) -> list[int]:
    """``--seeds`` as integers (argparse reports the error as ``argument --seeds: ...``)."""
    try:
        return [int(part) for part in text.split(',')]
    except ValueError:
        msg = f'{text!r} is not a comma-separated list of integer seeds (e.g. 0,1,2)'
        raise argparse.ArgumentTypeError(msg) from None


def _command_line(args: argparse.Namespace) -> str:
    """The command as parsed (``sys.argv`` is the host's when called as ``main(argv)``), plus
    the process's own argv when that differs; absolute paths made portable
    (:func:`uav_predict.training.record.portable_path`)."""
    words = ['uav-predict', 'train', '--data', portable_path(str(args.data)),
             '--out', portable_path(str(args.out))]
    seeds = None if args.seeds is None else ','.join(map(str, args.seeds))
    workers = None if args.workers == 1 else args.workers
    config = None if args.config is None else portable_path(str(args.config))
    for flag, value in (('--config', config), ('--seed', args.seed), ('--seeds', seeds),
                        ('--workers', workers), ('--epochs', args.epochs)):
        if value is not None:
            words += [flag, str(value)]
    if args.resume:
        words.append('--resume')
    command = shlex.join(words)
    process = shlex.join(
        portable_path(word) if word.startswith('/')
        else portable_text(word) for word in sys.argv)
    return command if process.endswith(shlex.join(words[1:])) else f'{command}  # in: {process}'


def run(args: argparse.Namespace) -> int:
    """Run ``uav-predict train``."""
    if args.seed is not None:
        check_seed(args.seed)
    for seed in args.seeds or ():
        check_seed(seed, '--seeds')
    require(args.workers >= 1, '--workers', args.workers, 'an integer >= 1')
    check_writable_folder(args.out)  # before any data is loaded: a bad --out fails at once
    config = with_overrides(load_run_config(args.config), seed=args.seed, epochs=args.epochs)
    if args.workers != 1 and args.seeds is None:
        msg = f'--workers {args.workers} needs --seeds (it trains ensemble members in parallel)'
        raise UavPredictError(msg)
    if args.resume and args.config is None:
        # Without --config, resume with the interrupted run's own config (for an ensemble:
        # the first member that has one; the members share it up to the seed).
        stored = read_checkpoint(resume_source(args.out, args.seeds)).get('run_config', {})
        config = with_overrides(from_mapping(RunConfig, stored), seed=args.seed,
                                epochs=args.epochs)
    tracks, frames = tracks_from_dataset(args.data)
    command = _command_line(args)
    if args.seeds is not None:
        results = train_ensemble(tracks, config, args.out, args.seeds, workers=args.workers,
                                 frames=frames, resume=args.resume, data_path=str(args.data),
                                 command_line=command)
        for seed, member in zip(args.seeds, results, strict=True):
            print(f'{member_name(seed)}: best validation NLL {member.best_val_nll:.4f} at '
                  f'epoch {member.best_epoch}')
        print(f'ensemble of {len(results)} members in {args.out / ENSEMBLE_FILE}')
        return 0
    result = train(tracks, config, args.out, frames=frames, resume=args.resume,
                   data_path=str(args.data), command_line=command)
    print(f'best validation NLL {result.best_val_nll:.4f} at epoch {result.best_epoch}; '
          f'model in {result.out_dir / BEST_FILE}')
    return 0
