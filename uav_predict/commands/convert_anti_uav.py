"""``uav-predict convert-anti-uav``: arguments of :func:`uav_predict.bag_convert.convert`."""

from __future__ import annotations

import argparse
from pathlib import Path

from uav_common.bags import DETECTIONS_TOPIC, OBSERVATION_TOPIC
from uav_common.limits import check_seed
from uav_predict.bag_convert import SENSORS, ConvertConfig, convert
from uav_predict.data.misses import Misses
from uav_predict.track_types import TrackerConfig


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
    parser.add_argument('--misses', default=None, metavar='RATE[:MEAN_BURST]',
                        help='hide detections as `uav-predict evaluate --misses` does (NaN '
                             'observations, absent ids with --multi-target); the sequence '
                             'table keeps the truth for the evaluator')
    parser.add_argument('--miss-seed', type=int, default=0,
                        help='seed of the hidden detections, 0 to 2**63 - 1 (default 0)')


def run(args: argparse.Namespace) -> int:
    check_seed(args.miss_seed, '--miss-seed')
    misses = (None if args.misses is None else
              Misses.parse(args.misses, seed=args.miss_seed,
                           max_run=TrackerConfig().max_coast_frames))
    config = ConvertConfig(fps=args.fps, sensor=args.sensor, frame_id=args.frame_id,
                           multi_target=args.multi_target, misses=misses)
    bags = convert(args.source, args.out, config, per_sequence=args.per_sequence,
                   overwrite=args.overwrite, progress=True)
    for bag in bags:
        print(bag)
    return 0
