"""``uav-predict convert-anti-uav``: arguments of :func:`uav_predict.bag_convert.convert`."""

from __future__ import annotations

import argparse
from pathlib import Path

from uav_common.bags import DETECTIONS_TOPIC, OBSERVATION_TOPIC
from uav_predict.bag_convert import SENSORS, ConvertConfig, convert
from uav_predict.commands.miss_options import add_miss_arguments, misses_from


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('source', type=Path, nargs='+',
                        help='Anti-UAV annotation file (txt/json) or folder; several go into '
                             'one bag in the order given')
    parser.add_argument('--out', type=Path, required=True,
                        help='bag folder to write (with --per-sequence: folder of bags)')
    parser.add_argument('--fps', type=float, default=ConvertConfig.fps,
                        help='frame rate for the stamps, Hz (default %(default)s)')
    parser.add_argument('--per-sequence', action='store_true', help='one bag per sequence')
    parser.add_argument('--sensor', choices=SENSORS, default=ConvertConfig.sensor,
                        help='keep only IR (640x512) or EO (1920x1080) sequences')
    parser.add_argument('--frame-id', default=ConvertConfig.frame_id,
                        help='header.frame_id of the observations (default %(default)s)')
    parser.add_argument('--overwrite', action='store_true', help='replace existing bags')
    parser.add_argument('--multi-target', action='store_true',
                        help=f'write detection clouds on {DETECTIONS_TOPIC} (one point per '
                             f'frame, id = sequence number) instead of {OBSERVATION_TOPIC}')
    add_miss_arguments(parser, 'as `uav-predict evaluate --misses` does (NaN observations, '
                               'absent ids with --multi-target); the sequence table keeps the '
                               'truth for the evaluator')


def run(args: argparse.Namespace) -> int:
    misses = misses_from(args)
    config = ConvertConfig(fps=args.fps, sensor=args.sensor, frame_id=args.frame_id,
                           multi_target=args.multi_target, misses=misses)
    bags = convert(args.source, args.out, config, per_sequence=args.per_sequence,
                   overwrite=args.overwrite, progress=True)
    for bag in bags:
        print(bag)
    return 0
