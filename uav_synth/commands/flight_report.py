"""``uav-synth flight-report``: arguments of :func:`uav_synth.flight.report.write_report`."""

from __future__ import annotations

import argparse
from pathlib import Path

from uav_common.limits import check_seed
from uav_synth.flight.report import write_report
from uav_synth.flight.simulate import SimulationConfig


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--count', type=int, default=20, help='flights to simulate')
    parser.add_argument('--seed', type=int, default=0,
                        help='generator seed, 0 to 2**63 - 1 (default 0)')
    parser.add_argument('--out', type=Path, required=True, help='output folder')
    parser.add_argument('--rate-hz', type=float, default=SimulationConfig().rate_hz,
                        help='integration and control rate')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing --out')


def run(args: argparse.Namespace) -> int:
    check_seed(args.seed)
    markdown = write_report(args.out, count=args.count, seed=args.seed,
                            config=SimulationConfig(rate_hz=args.rate_hz),
                            overwrite=args.overwrite)
    print(markdown)
    print(f'wrote {args.out}/flight.png, tracking_error.csv, tracking_error.md')
    return 0
