"""``uav-synth export-bag``: arguments of :func:`uav_synth.bag_export.export_bag`."""

from __future__ import annotations

import argparse
from pathlib import Path

from uav_common.bags import BAG_OUTPUT, DETECTIONS_TOPIC, OBSERVATION_TOPIC
from uav_common.configuration import require
from uav_common.output_checks import check_output_folder
from uav_synth.bag_export import ExportConfig, export_bag
from uav_synth.dataset import Dataset, load_dataset


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('dataset', type=Path, help='dataset folder (uav-synth generate)')
    parser.add_argument('--out', type=Path, required=True, help='bag folder to write')
    parser.add_argument('--gap', type=float, default=ExportConfig.gap_s,
                        help='seconds between trajectories (default %(default)s)')
    parser.add_argument('--frame-id', default=ExportConfig.camera_frame_id,
                        help='camera optical frame id (default %(default)s)')
    parser.add_argument('--limit', type=int, default=None,
                        help='export only the first N trajectories')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing bag')
    parser.add_argument('--multi-target', action='store_true',
                        help=f'write detection clouds on {DETECTIONS_TOPIC} (id = candidate '
                             f'index) instead of {OBSERVATION_TOPIC}')


def run(args: argparse.Namespace) -> int:
    config = ExportConfig(camera_frame_id=args.frame_id, gap_s=args.gap,
                          multi_target=args.multi_target)
    check_output_folder(args.out, BAG_OUTPUT, overwrite=args.overwrite)
    dataset = load_dataset(args.dataset)
    if args.limit is not None:
        require(args.limit >= 1, '--limit', args.limit, 'a positive integer')
        dataset = Dataset(dataset.records[:args.limit], dataset.config, dataset.metadata,
                          dataset.path)
    rows = export_bag(dataset, args.out, config, overwrite=args.overwrite, progress=True)
    frames = sum(r['frames'] for r in rows)
    print(f'wrote {args.out}: {len(rows)} trajectories, {frames} frames '
          f'({frames + len(rows)} observations: one closing NaN per trajectory)')
    return 0
