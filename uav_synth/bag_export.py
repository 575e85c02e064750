"""A synthetic dataset as a rosbag2 (mcap): the core of ``uav-synth export-bag``.

Pure core (no rclpy): messages are built and CDR-serialised with the rosbags Jazzy typestore,
so the bag plays with a stock ``ros2 bag play`` and with the project's own replay. The layout
is the Anti-UAV converter's (:mod:`uav_predict.bag_convert`) plus ground truth
(``/uav/ground_truth``, world frame) and the camera pose per frame (``/camera/pose``); with
``multi_target`` the observations are one ``/camera/detections`` cloud per frame, ``id`` =
the trajectory's candidate index. Each trajectory is closed by a NaN observation one frame
period after its last frame, then a ``gap_s`` gap; every trajectory keeps its own fps on one
timeline starting at ``start_time_s`` (fixed, so an export is reproducible). Topics in full:
docs/SYNTHESIS.md ("Exporting a bag").
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from uav_common.bags import (
    CAMERA_INFO_TOPIC,
    CAMERA_INFO_TYPE,
    CAMERA_POSE_TOPIC,
    CLOUD_TYPE,
    DETECTIONS_TOPIC,
    GROUND_TRUTH_TOPIC,
    LATCHED_QOS,
    OBSERVATION_TOPIC,
    OBSERVATION_TYPE,
    POSE_TYPE,
    SEQUENCE_TOPIC,
    SEQUENCE_TYPE,
    SEQUENCES_KEY,
    STREAM_QOS,
    camera_info_cdr,
    connect,
    detection_cdr,
    mcap_bag,
    point_cdr,
    pose_cdr,
    string_cdr,
)
from uav_common.configuration import require
from uav_common.output_checks import OutputError
from uav_common.track_contract import END_OF_TRACK_Z
from uav_synth.dataset import Dataset

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class ExportConfig:
    """How a dataset becomes a bag.

    Attributes:
        camera_frame_id: ``frame_id`` of observations and camera info (camera optical frame).
        world_frame_id: ``frame_id`` of ground truth and camera poses.
        start_time_s: Stamp of the first frame, seconds since the epoch.
        gap_s: Time between one trajectory's closing NaN and the next trajectory's first frame.
        multi_target: Write detection clouds on ``/camera/detections`` (``id`` = candidate
            index) instead of PointStamped on ``/uav/observation``.
    """

    camera_frame_id: str = 'camera_optical_frame'
    world_frame_id: str = 'world'
    start_time_s: float = 1_600_000_000.0
    gap_s: float = 2.0
    multi_target: bool = False

    def __post_init__(self) -> None:
        require(bool(self.camera_frame_id), 'camera_frame_id', self.camera_frame_id,
                'a non-empty string')
        require(bool(self.world_frame_id), 'world_frame_id', self.world_frame_id,
                'a non-empty string')
        require(math.isfinite(self.start_time_s) and self.start_time_s >= 0, 'start_time_s',
                self.start_time_s, 'a non-negative number of seconds')
        require(math.isfinite(self.gap_s) and self.gap_s > 0, 'gap_s', self.gap_s,
                'a positive number of seconds')
        require(isinstance(self.multi_target, bool), 'multi_target', self.multi_target,
                'true or false')


def sequence_name(index: int) -> str:
    return f'synth_{index:06d}'


def _sequence_rows(dataset: Dataset, config: ExportConfig) -> list[dict[str, Any]]:
    """The bag's sequence table: one row per trajectory, laid out one after the other."""
    rows: list[dict[str, Any]] = []
    start_ns = round(config.start_time_s * 1e9)
    for record in dataset:
        rows.append({'name': sequence_name(record.index), 'index': record.index,
                     'start_ns': start_ns, 'frames': record.frames, 'fps': record.fps,
                     'width_px': record.intrinsics.width_px,
                     'height_px': record.intrinsics.height_px})
        if config.multi_target:
            rows[-1]['target_id'] = int(record.index)
        # The closing NaN is one period after the last frame, then the gap.
        start_ns += round(record.frames * 1e9 / record.fps) + round(config.gap_s * 1e9)
    return rows


def export_bag(dataset: Dataset, out: str | Path, config: ExportConfig | None = None, *,
               overwrite: bool = False, progress: bool = False) -> list[dict[str, Any]]:
    """Write every trajectory of ``dataset`` into one mcap bag at ``out`` (atomically).

    Returns:
        One row per trajectory: name, index, start_ns, frames, fps, width_px, height_px.

    Raises:
        OutputError: If ``out`` exists without ``overwrite`` or the bag cannot be written.
    """
    config = config or ExportConfig()
    out = Path(out)
    if len(dataset) == 0:
        msg = f'{dataset.path}: the dataset holds no trajectory; no bag written'
        raise OutputError(msg)
    rows = _sequence_rows(dataset, config)
    total = sum(r.frames + 1 for r in dataset)
    nan = np.full(3, np.nan)
    with mcap_bag(out, overwrite=overwrite, error=OutputError) as writer:
        writer.set_custom_data(SEQUENCES_KEY, json.dumps(rows))
        multi = config.multi_target
        obs = (connect(writer, DETECTIONS_TOPIC, CLOUD_TYPE, STREAM_QOS) if multi
               else connect(writer, OBSERVATION_TOPIC, OBSERVATION_TYPE, STREAM_QOS))
        truth = connect(writer, GROUND_TRUTH_TOPIC, OBSERVATION_TYPE, STREAM_QOS)
        pose = connect(writer, CAMERA_POSE_TOPIC, POSE_TYPE, STREAM_QOS)
        info = connect(writer, CAMERA_INFO_TOPIC, CAMERA_INFO_TYPE, LATCHED_QOS)
        name = connect(writer, SEQUENCE_TOPIC, SEQUENCE_TYPE, LATCHED_QOS)
        cam, world = config.camera_frame_id, config.world_frame_id
        with tqdm(total=total, unit='frame', disable=not progress, desc='export-bag') as bar:
            for record, row in zip(dataset, rows, strict=True):
                t0 = row['start_ns']
                writer.write(name, t0, string_cdr(row['name']))
                writer.write(info, t0, camera_info_cdr(t0, record.intrinsics, cam))
                quats = Rotation.from_matrix(
                    record.camera_rotation_world_from_camera).as_quat()  # [T, 4] xyzw
                uvz = np.column_stack([record.track_uv, np.zeros(record.frames)])
                stamps = t0 + np.round(np.arange(record.frames + 1) * 1e9
                                       / record.fps).astype(np.int64)
                for k in range(record.frames):
                    t = int(stamps[k])
                    writer.write(obs, t, detection_cdr(t, record.index, uvz[k, :2], cam)
                                 if multi else point_cdr(t, uvz[k], cam))
                    writer.write(truth, t, point_cdr(t, record.points_world[k], world))
                    writer.write(pose, t, pose_cdr(
                        t, record.camera_position_world[k], quats[k], world))
                t_end = int(stamps[-1])
                # the end of the track (a NaN point of its id; NaN with z = END_OF_TRACK_Z)
                writer.write(obs, t_end, detection_cdr(t_end, record.index, nan[:2], cam)
                             if multi else point_cdr(t_end, (*nan[:2], END_OF_TRACK_Z), cam))
                bar.update(record.frames + 1)
    logger.info('wrote %s: %d trajectories, %d frames, %d observations (with the closing NaNs)',
                out, len(rows), total - len(rows), total)
    return rows
