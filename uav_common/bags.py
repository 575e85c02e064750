"""rosbag2 (mcap) output of the project, with rosbags: the bag contract (topics, types, QoS, the
sequence table), the CDR messages and writing a bag atomically.

Pure core (no rclpy): messages are CDR-serialised with the rosbags Jazzy typestore, so the bags
play with a stock ``ros2 bag play``. Connections record the QoS profile a live publisher of the
topic would offer (``offered_qos_profiles``), which ``ros2 bag play`` offers again on replay.
Every chunk, the data section and the summary carry a CRC-32 (:mod:`uav_common.mcap_crc`;
rosbags itself writes 0), so a reader can tell a corrupt bag from a real one
(:mod:`uav_common.bag_reader`, which reads the observation topic back).

Writers: ``uav-synth export-bag`` (:mod:`uav_synth.bag_export`) and ``uav-predict
convert-anti-uav`` (:mod:`uav_predict.bag_convert`). The layout is in docs/ROS_INTERFACE.md
and bags/README.md.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.errors import WriterError
from rosbags.typesys import Stores, get_typestore

from uav_common.cloud_layout import CloudData, pack_detections
from uav_common.files import atomic_directory
from uav_common.mcap_crc import McapCrcError, write_crcs
from uav_common.output_checks import OutputKind

LOG = logging.getLogger(__name__)

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

# ---------------------------------------------------------------------------------------------
# The contract: topics, types, the sequence table

#: One observation of one target per frame: ``(u, v)`` px in ``point.x, point.y``, ``z = 0``.
OBSERVATION_TOPIC = '/uav/observation'
OBSERVATION_TYPE = 'geometry_msgs/msg/PointStamped'
#: The detection clouds of the multi-target form (docs/ROS_INTERFACE.md).
DETECTIONS_TOPIC = '/camera/detections'
CLOUD_TYPE = 'sensor_msgs/msg/PointCloud2'
DETECTIONS_TYPE = CLOUD_TYPE
CAMERA_INFO_TOPIC = '/camera/camera_info'
CAMERA_INFO_TYPE = 'sensor_msgs/msg/CameraInfo'
#: The sequence name, at the start of every sequence.
SEQUENCE_TOPIC = '/uav/sequence'
SEQUENCE_TYPE = 'std_msgs/msg/String'
#: Synthetic bags only: the 3D centre of mass in ``world``, and the camera's pose.
GROUND_TRUTH_TOPIC = '/uav/ground_truth'
CAMERA_POSE_TOPIC = '/camera/pose'
POSE_TYPE = 'geometry_msgs/msg/PoseStamped'
#: Key of the sequence table in the bag metadata's ``custom_data``.
SEQUENCES_KEY = 'uav_traj.sequences'
#: The topics read when none is named, in this order.
AUTO_TOPICS = (OBSERVATION_TOPIC, DETECTIONS_TOPIC)


class CameraIntrinsics(Protocol):
    """What a CameraInfo message is made of (:class:`uav_common.sensors.Intrinsics` is one)."""

    @property
    def width_px(self) -> int: ...
    @property
    def height_px(self) -> int: ...
    @property
    def fx_px(self) -> float: ...
    @property
    def fy_px(self) -> float: ...
    @property
    def cx_px(self) -> float: ...
    @property
    def cy_px(self) -> float: ...
    @property
    def distortion(self) -> Any: ...
    @property
    def matrix(self) -> np.ndarray: ...


# ---------------------------------------------------------------------------------------------
# QoS and messages

_INFINITE = QosTime(0, 0)


def reliable_qos(depth: int, durability: QosDurability) -> Qos:
    """A reliable keep-last profile (what a live publisher of this topic would offer).

    Reliable rather than the sensor-data best-effort: a reliable offer matches both reliable
    and best-effort subscribers, and a replay must not silently drop observations.
    """
    return Qos(QosHistory.KEEP_LAST, depth, QosReliability.RELIABLE, durability, _INFINITE,
               _INFINITE, QosLiveliness.AUTOMATIC, _INFINITE, False)


#: Per-frame topics (observations, ground truth, poses).
STREAM_QOS = reliable_qos(10, QosDurability.VOLATILE)
#: Once-per-sequence topics (camera info, sequence name), like a latched topic.
LATCHED_QOS = reliable_qos(1, QosDurability.TRANSIENT_LOCAL)


def stamped_header(ns: int, frame_id: str) -> Any:
    """A rosbags ``std_msgs/msg/Header`` stamped ``ns`` nanoseconds since the epoch."""
    Time = TYPESTORE.types['builtin_interfaces/msg/Time']
    return TYPESTORE.types['std_msgs/msg/Header'](
        stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=frame_id)


def camera_info_cdr(stamp_ns: int, intr: CameraIntrinsics, frame_id: str) -> bytes:
    """A serialised CameraInfo (plumb_bob distortion, identity rectification)."""
    P = np.array([intr.fx_px, 0.0, intr.cx_px, 0.0, 0.0, intr.fy_px, intr.cy_px, 0.0,
                  0.0, 0.0, 1.0, 0.0])
    Roi = TYPESTORE.types['sensor_msgs/msg/RegionOfInterest']
    msg = TYPESTORE.types[CAMERA_INFO_TYPE](
        header=stamped_header(stamp_ns, frame_id), height=intr.height_px, width=intr.width_px,
        distortion_model='plumb_bob', d=np.array(intr.distortion, dtype=np.float64),
        k=intr.matrix.ravel(), r=np.eye(3).ravel(), p=P, binning_x=0, binning_y=0,
        roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
    return bytes(TYPESTORE.serialize_cdr(msg, CAMERA_INFO_TYPE))


def cloud_cdr(stamp_ns: int, frame_id: str, cloud: CloudData) -> bytes:
    """A serialised PointCloud2 (``height`` 1) of packed cloud data
    (:mod:`uav_common.cloud_layout`: the multi-target detection and prediction layouts)."""
    T = TYPESTORE.types
    fields = [T['sensor_msgs/msg/PointField'](name=f.name, offset=f.offset, datatype=f.datatype,
                                              count=1) for f in cloud.fields]
    msg = T[CLOUD_TYPE](header=stamped_header(stamp_ns, frame_id), height=1,
                        width=cloud.width, fields=fields, is_bigendian=False,
                        point_step=cloud.point_step, row_step=cloud.row_step,
                        data=np.frombuffer(cloud.data, dtype=np.uint8),
                        is_dense=cloud.is_dense)
    return bytes(TYPESTORE.serialize_cdr(msg, CLOUD_TYPE))


def point_cdr(stamp_ns: int, xyz: Sequence[float] | np.ndarray, frame_id: str) -> bytes:
    """A serialised PointStamped (an observation has ``(u, v, 0)``; NaN when absent)."""
    Point = TYPESTORE.types['geometry_msgs/msg/Point']
    msg = TYPESTORE.types[OBSERVATION_TYPE](header=stamped_header(stamp_ns, frame_id),
                                            point=Point(x=float(xyz[0]), y=float(xyz[1]),
                                                        z=float(xyz[2])))
    return bytes(TYPESTORE.serialize_cdr(msg, OBSERVATION_TYPE))


def observation_cdr(stamp_ns: int, uv_px: Sequence[float] | np.ndarray, frame_id: str) -> bytes:
    """A serialised observation: PointStamped ``(u, v, 0)`` px (NaN when absent)."""
    return point_cdr(stamp_ns, (float(uv_px[0]), float(uv_px[1]), 0.0), frame_id)


def pose_cdr(stamp_ns: int, position: np.ndarray, quat_xyzw: np.ndarray, frame_id: str) -> bytes:
    """A serialised PoseStamped."""
    T = TYPESTORE.types
    pose = T['geometry_msgs/msg/Pose'](
        position=T['geometry_msgs/msg/Point'](x=float(position[0]), y=float(position[1]),
                                              z=float(position[2])),
        orientation=T['geometry_msgs/msg/Quaternion'](x=float(quat_xyzw[0]),
                                                      y=float(quat_xyzw[1]),
                                                      z=float(quat_xyzw[2]),
                                                      w=float(quat_xyzw[3])))
    msg = T[POSE_TYPE](header=stamped_header(stamp_ns, frame_id), pose=pose)
    return bytes(TYPESTORE.serialize_cdr(msg, POSE_TYPE))


def string_cdr(text: str) -> bytes:
    """A serialised std_msgs/String (a sequence name)."""
    msg = TYPESTORE.types[SEQUENCE_TYPE](data=text)
    return bytes(TYPESTORE.serialize_cdr(msg, SEQUENCE_TYPE))


def detection_cdr(stamp_ns: int, target_id: int, uv_px: np.ndarray, frame_id: str) -> bytes:
    """A serialised detection PointCloud2 of one target (NaN ``uv_px``: the target is lost)."""
    return cloud_cdr(stamp_ns, frame_id, pack_detections([target_id], np.reshape(uv_px, (1, 2))))


# ---------------------------------------------------------------------------------------------
# Writing


def connect(writer: Writer, topic: str, msgtype: str, qos: Qos) -> Any:
    """Add a connection of Jazzy ``msgtype`` on ``topic`` that records ``qos`` as offered."""
    return writer.add_connection(topic, msgtype, typestore=TYPESTORE,
                                 offered_qos_profiles=[qos])


def _is_bag_metadata(path: Path) -> bool:
    return 'rosbag2_bagfile_information' in path.read_text(encoding='utf-8')[:4096]


#: A rosbag2 mcap bag folder (what ``--overwrite`` may replace).
BAG_OUTPUT = OutputKind('bag', 'metadata.yaml', ('metadata.yaml', '*.mcap'), _is_bag_metadata)


@contextlib.contextmanager
def mcap_bag(out: Path, *, overwrite: bool, error: type[Exception]) -> Iterator[Writer]:
    """Yield an open rosbags mcap ``Writer`` for a bag that appears at ``out`` only when done.

    Args:
        out: The bag folder to create (atomically, see :func:`uav_common.files.atomic_directory`).
        overwrite: Replace an existing bag at ``out``.
        error: Raised (``cannot write bag <out>: ...``) when rosbags cannot write the bag.

    Raises:
        OutputError: If ``out`` exists without ``overwrite``, is not a bag, or cannot be
            written.
    """
    try:
        with atomic_directory(out, BAG_OUTPUT, overwrite=overwrite) as tmp:
            inner = tmp / out.name  # rosbags creates the bag folder itself and names files by it
            with Writer(inner, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
                yield writer
            for mcap in inner.glob('*.mcap'):  # rosbags writes every CRC as 0: fill them in
                write_crcs(mcap)
            for item in inner.iterdir():
                os.replace(item, tmp / item.name)
            inner.rmdir()
    except (WriterError, McapCrcError) as exc:
        msg = f'cannot write bag {out}: {exc}'
        raise error(msg) from exc
