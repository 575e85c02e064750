"""``uav-synth project-flights``: real flight logs seen by virtual cameras, as annotations.

Writes Anti-UAV JSON annotations that ``uav-predict evaluate --annotations OUT`` scores (see
:mod:`uav_synth.flight_logs` and docs/LABEL_STYLES.md). Validation only: never train on them.

Example (``LOGS``: a folder of flight logs, e.g. the EuRoC MAV ground truths; their format:
docs/EVALUATION.md, "Annotation formats")::

    uav-synth project-flights LOGS --out data/euroc_ir \\
        --sensor ir --cameras 4 --fps 30 --style mixture --seed 0
"""

from __future__ import annotations

import argparse
from pathlib import Path

from uav_common.errors import ConfigError
from uav_common.label_styles import STYLES
from uav_common.limits import check_seed
from uav_common.output_checks import check_output_folder
from uav_synth.flight_logs import ProjectionConfig, flight_log_files, project_flights
from uav_synth.label_styles import MIXTURE, check_style_name
from uav_synth.labelled_sequences import LABELS_OUTPUT, SENSORS, write_annotations


def _style(text: str) -> str:
    try:
        return check_style_name(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def add_label_options(parser: argparse.ArgumentParser) -> None:
    """The options ``project-flights`` and ``label-dataset`` share."""
    parser.add_argument('--out', type=Path, required=True,
                        help='folder to create: one <sequence>/IR_label.json (or '
                             'RGB_label.json) per sequence and projection.yaml')
    parser.add_argument('--style', type=_style, default='exact', metavar='STYLE',
                        help=f'label style: {", ".join(STYLES)}, several joined by + '
                             f'(applied left to right, e.g. slow+held) or {MIXTURE} (one '
                             'style drawn per sequence, equal weights); default exact')
    parser.add_argument('--seed', type=int, default=0,
                        help='run seed, 0 to 2**63 - 1 (default 0)')
    parser.add_argument('--drone-size-m', type=float, default=0.5,
                        help='nominal drone size, m: the box side at its depth (default 0.5)')
    parser.add_argument('--overwrite', action='store_true',
                        help='replace an existing output folder this command wrote')


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('logs', nargs='+', type=Path,
                        help='flight log files or folders of them ("timestamp tx ty tz qx qy '
                             'qz qw" per line)')
    add_label_options(parser)
    parser.add_argument('--sensor', choices=tuple(SENSORS), default='ir',
                        help='camera preset: ir 640x512 (IR_label.json) or eo 1920x1080 '
                             '(RGB_label.json); default ir')
    parser.add_argument('--cameras', type=int, default=4, help='cameras per flight (default 4)')
    parser.add_argument('--fps', type=float, default=30.0,
                        help='camera frame rate the log is resampled to (default 30)')
    parser.add_argument('--distance-m', type=float, nargs=2, metavar=('LOW', 'HIGH'),
                        default=None,
                        help='camera distance to the flight centre, m, uniform (raised to the '
                             'distance at which the flight fits the image); default: that '
                             'fitting distance. Far, small targets: --distance-m 50 200')
    parser.add_argument('--margin', type=float, default=0.1,
                        help='image margin kept free on each side when fitting, a fraction '
                             'of the image size (default 0.1)')


def run(args: argparse.Namespace) -> int:
    check_seed(args.seed)
    config = ProjectionConfig(
        cameras=args.cameras, sensor=args.sensor, fps=args.fps, style=args.style,
        distance_m=None if args.distance_m is None else tuple(args.distance_m),
        margin_fraction=args.margin, drone_size_m=args.drone_size_m)
    files = flight_log_files(args.logs)
    check_output_folder(args.out, LABELS_OUTPUT, overwrite=args.overwrite)
    sequences, record = project_flights(files, config, args.seed, out=args.out)
    write_annotations(args.out, sequences, sensor=config.sensor, record=record,
                      overwrite=args.overwrite)
    print(f'wrote {len(sequences)} sequences ({len(files)} flights x {config.cameras} '
          f'cameras, style {config.style}) to {args.out}')
    return 0
