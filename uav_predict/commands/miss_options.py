"""The ``--misses`` / ``--miss-seed`` options that ``uav-predict evaluate`` and
``convert-anti-uav`` share (:class:`uav_predict.data.misses.Misses`)."""

from __future__ import annotations

import argparse
from typing import Any

from uav_common.limits import check_seed
from uav_predict.data.misses import Misses


def add_miss_arguments(parser: argparse.ArgumentParser, what: str) -> None:
    """``--misses RATE[:MEAN_BURST]`` (``what``: what the hidden detections become) and
    ``--miss-seed S``."""
    parser.add_argument('--misses', default=None, metavar='RATE[:MEAN_BURST]',
                        help=f'hide detections as a detector misses them: independent misses '
                             f'at RATE (e.g. 0.2), or bursts of mean length MEAN_BURST frames '
                             f'at the same rate (e.g. 0.2:3); {what}')
    parser.add_argument('--miss-seed', type=int, default=0,
                        help='seed of the hidden detections, 0 to 2**63 - 1 (default 0)')


def misses_from(args: Any) -> Misses | None:
    """The misses the options ask for (None without ``--misses``).

    Raises:
        ConfigError, EvaluationError: One line naming the bad option.
    """
    check_seed(args.miss_seed, '--miss-seed')
    return None if args.misses is None else Misses.parse(args.misses, seed=args.miss_seed)
