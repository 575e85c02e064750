"""``uav-predict experts``: arguments of :func:`uav_predict.training.ensemble.write_experts`.

``uav-predict experts MODEL_DIR NAME=MEMBER[,MEMBER...] [NAME=...] [--overwrite]``
"""

from __future__ import annotations

import argparse
from pathlib import Path

from uav_predict.errors import UavPredictError
from uav_predict.training.ensemble import write_experts


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('model_dir', type=Path, help='the ensemble folder')
    parser.add_argument('experts', nargs='+', metavar='NAME=MEMBER[,MEMBER...]',
                        help='an expert and its member folders, relative to MODEL_DIR '
                             '(e.g. anti_uav=seed0,seed1,seed2 label_styles=styles_seed0)')
    parser.add_argument('--overwrite', action='store_true',
                        help='replace an existing ensemble.yaml')


def parse_experts(words: list[str]) -> dict[str, list[str]]:
    """``['a=x,y', 'b=z']`` -> ``{'a': ['x', 'y'], 'b': ['z']}``.

    Raises:
        UavPredictError: On a word without ``=``, an empty name or member, or a name twice.
    """
    experts: dict[str, list[str]] = {}
    for word in words:
        name, equals, members = word.partition('=')
        group = members.split(',')
        if not equals or not name or not all(group) or name in experts:
            msg = (f'expected NAME=MEMBER[,MEMBER...] with distinct names, got {word!r}')
            raise UavPredictError(msg)
        experts[name] = group
    return experts


def run(args: argparse.Namespace) -> int:
    print(write_experts(args.model_dir, parse_experts(args.experts), overwrite=args.overwrite))
    return 0
