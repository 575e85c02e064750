"""Writing rosbag2 (mcap) bags with rosbags: shared by ``uav-synth export-bag`` and
``uav-predict convert-anti-uav``.

Pure core (no rclpy): messages are CDR-serialised with the rosbags Jazzy typestore, so the bags
play with a stock ``ros2 bag play``. Connections record the QoS profile a live publisher of the
topic would offer (``offered_qos_profiles``), which ``ros2 bag play`` offers again on replay.
Every chunk, the data section and the summary carry a CRC-32 (:mod:`uav_synth.mcap_crc`;
rosbags itself writes 0), so a reader can tell a corrupt bag from a real one.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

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

from uav_synth.camera import Intrinsics
from uav_synth.cloud_layout import CloudData
from uav_synth.files import OutputKind, atomic_directory
from uav_synth.mcap_crc import McapCrcError, write_crcs

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
CAMERA_INFO_TYPE = 'sensor_msgs/msg/CameraInfo'
CLOUD_TYPE = 'sensor_msgs/msg/PointCloud2'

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


def camera_info_cdr(stamp_ns: int, intr: Intrinsics, frame_id: str) -> bytes:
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
    (:mod:`uav_synth.cloud_layout`: the multi-target detection and prediction layouts)."""
    T = TYPESTORE.types
    fields = [T['sensor_msgs/msg/PointField'](name=f.name, offset=f.offset, datatype=f.datatype,
                                              count=1) for f in cloud.fields]
    msg = T[CLOUD_TYPE](header=stamped_header(stamp_ns, frame_id), height=1,
                        width=cloud.width, fields=fields, is_bigendian=False,
                        point_step=cloud.point_step, row_step=cloud.row_step,
                        data=np.frombuffer(cloud.data, dtype=np.uint8),
                        is_dense=cloud.is_dense)
    return bytes(TYPESTORE.serialize_cdr(msg, CLOUD_TYPE))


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
        out: The bag folder to create (atomically, see :func:`uav_synth.files.atomic_directory`).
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
