"""rosbag2 (mcap) I/O of the project, with rosbags: the bag contract (topics, types, QoS, the
sequence table), the CDR messages, writing a bag atomically and reading its observation topic.

Pure core (no rclpy): messages are CDR-serialised with the rosbags Jazzy typestore, so the bags
play with a stock ``ros2 bag play``. Connections record the QoS profile a live publisher of the
topic would offer (``offered_qos_profiles``), which ``ros2 bag play`` offers again on replay.
Every chunk, the data section and the summary carry a CRC-32 (:mod:`uav_common.mcap_crc`;
rosbags itself writes 0), so a reader can tell a corrupt bag from a real one: before a bag's
data is used, :func:`verify_bag` checks every CRC its mcap files carry and that the sequence
table in ``metadata.yaml`` equals the CRC-protected copy inside the mcap file.

Writers: ``uav-synth export-bag`` (:mod:`uav_synth.bag_export`) and ``uav-predict
convert-anti-uav`` (:mod:`uav_predict.bag_convert`). Readers: the bag replay and the live
evaluator (:mod:`uav_predict.bag_replay`, :mod:`uav_predict.ros.evaluator_node`). The layout
is in docs/ROS_INTERFACE.md and bags/README.md.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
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
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.errors import ReaderError, WriterError
from rosbags.typesys import Stores, get_typestore

from uav_common.cloud_layout import CloudData, Field, pack_detections, unpack_detections
from uav_common.errors import BagError, excerpt
from uav_common.files import atomic_directory
from uav_common.mcap_crc import CrcReport, McapCrcError, verify_crcs, write_crcs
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


# ---------------------------------------------------------------------------------------------
# Reading


@dataclass(frozen=True)
class RawObservation:
    """One recorded observation message.

    Attributes:
        log_time_ns: When the recorder logged it (bag time), ns.
        stamp_ns: Its ``header.stamp``, ns (what the predictor stamps its outputs with).
        data: The serialised message exactly as recorded (CDR with encapsulation header).
        uv_px: ``(u, v)`` px from ``point.x, point.y``; NaN when the target was not seen.
        valid_stamp: False for a header stamp no output could carry; ``stamp_ns`` is then
            the log time and ``uv_px`` NaN (see :func:`read_observation_bag`).
        detections: For a detection cloud, ``(id, u, v)`` of every point (``uv_px`` is then
            NaN); None for a PointStamped.
    """

    log_time_ns: int
    stamp_ns: int
    data: bytes
    uv_px: tuple[float, float]
    valid_stamp: bool = True
    detections: tuple[tuple[int, float, float], ...] | None = None

    @property
    def answer_due(self) -> bool:
        """True when the predictor owes an answer: a finite observation, or a cloud with a
        finite detection (one answer per cloud; one without any may get one or none)."""
        if not self.valid_stamp:
            return False
        if self.detections is None:
            return math.isfinite(self.uv_px[0]) and math.isfinite(self.uv_px[1])
        return any(math.isfinite(u) and math.isfinite(v) for _, u, v in self.detections)


@dataclass(frozen=True)
class ObservationBag:
    """The observation topic of one bag.

    Attributes:
        path: The bag folder.
        topic: The topic read.
        msgtype: Its ROS type name (``geometry_msgs/msg/PointStamped``, or
            ``sensor_msgs/msg/PointCloud2`` for detection clouds).
        qos: The QoS profiles the recorder saw offered (may be empty).
        messages: Every message on the topic, in log-time order.
        custom_data: The bag metadata's ``custom_data``.
        sequence_markers: ``(log_time_ns, name)`` of every ``/uav/sequence`` message.
        camera_infos: ``(log_time_ns, topic, CDR bytes)`` of every ``sensor_msgs/CameraInfo``
            message in the bag, in log-time order (replayed for ``position_input`` models).
    """

    path: Path
    topic: str
    msgtype: str
    qos: tuple[Qos, ...]
    messages: tuple[RawObservation, ...]
    custom_data: dict[str, str]
    sequence_markers: tuple[tuple[int, str], ...]
    camera_infos: tuple[tuple[int, str, bytes], ...] = ()

    @property
    def multi_target(self) -> bool:
        """True for a detection-cloud topic (the multi-target form)."""
        return self.msgtype == DETECTIONS_TYPE

    @property
    def stamps_ns(self) -> np.ndarray:
        """``[M]`` int64 header stamps, ns."""
        return np.array([m.stamp_ns for m in self.messages], dtype=np.int64)

    @property
    def uv_px(self) -> np.ndarray:
        """``[M, 2]`` px observations, NaN where absent."""
        return np.array([m.uv_px for m in self.messages], dtype=float).reshape(-1, 2)


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def verify_bag(path: Path | str) -> list[CrcReport]:
    """Check the CRCs of every mcap file of bag ``path`` (a folder or one ``.mcap`` file).

    A file without CRCs (stored as 0) passes with a warning: its corruption cannot be detected.

    Returns:
        One report per mcap file checked (none for a sqlite3 bag).

    Raises:
        BagError: ``bag <path> is corrupt: <file>: chunk <i> ... fails its CRC check ...``
            (one line) for a mismatch or a malformed file; ``cannot read bag`` if unreadable.
    """
    path = Path(path)
    files = sorted(path.glob('*.mcap')) if path.is_dir() else [path]
    files = [f for f in files if f.suffix == '.mcap']
    reports = []
    for mcap in files:
        try:
            reports.append(verify_crcs(mcap))
        except McapCrcError as exc:
            msg = f'bag {path} is corrupt: {exc}'
            raise BagError(msg) from exc
        except OSError as exc:
            msg = f'cannot read bag {path}: {exc.strerror or exc}'
            raise BagError(msg) from exc
    missing = [r for r in reports if not r.complete]
    if not reports or missing:
        what = ('no mcap file' if not reports else
                ', '.join(f'{r.path.name} ({r.chunks_without_crc} of {r.chunks} chunks'
                          f'{"" if r.data_crc else ", data section"}'
                          f'{"" if r.summary_crc else ", summary"})' for r in missing))
        LOG.warning('bag %s: no CRC to check in %s; corruption cannot be detected (bags written '
                    'by this project carry CRCs)', path, what)
    return reports


def _check_sequence_table(path: Path, reports: list[CrcReport], custom: dict[str, str]) -> None:
    """The sequence table of ``metadata.yaml`` must equal the CRC-checked copy in the mcap."""
    import yaml

    for report in reports:
        if not report.data_crc or report.metadata is None:
            continue
        try:
            embedded = (yaml.safe_load(report.metadata) or {}).get('custom_data') or {}
        except (yaml.YAMLError, AttributeError, RecursionError):
            continue  # a CRC-valid file from another writer: nothing to compare with
        if SEQUENCES_KEY in embedded and embedded.get(SEQUENCES_KEY) != custom.get(
                SEQUENCES_KEY):
            msg = (f'bag {path} is corrupt: metadata.yaml custom_data {SEQUENCES_KEY!r} '
                   f'({excerpt(custom.get(SEQUENCES_KEY))}) differs from the CRC-checked copy '
                   f'in {report.path.name}')
            raise BagError(msg)


def _observation(log_time_ns: int, msg: Any, data: bytes) -> RawObservation:
    """A recorded observation; one with a stamp no output could carry (before the epoch, or
    ``nanosec`` not below 10^9) is absent: the predictor drops such a message (counted as
    invalid), so no prediction is due for it. Its log time orders it among the others."""
    sec, nanosec = int(msg.header.stamp.sec), int(msg.header.stamp.nanosec)
    if sec < 0 or not 0 <= nanosec < 1_000_000_000:
        return RawObservation(log_time_ns, log_time_ns, data, (math.nan, math.nan), False)
    return RawObservation(log_time_ns, sec * 1_000_000_000 + nanosec, data,
                          (float(msg.point.x), float(msg.point.y)))


def _detections(log_time_ns: int, msg: Any, data: bytes) -> RawObservation:
    """A recorded detection cloud (a bad stamp: an absent frame, as for :func:`_observation`).

    Raises:
        CloudLayoutError: If the cloud does not follow the detection layout.
    """
    sec, nanosec = int(msg.header.stamp.sec), int(msg.header.stamp.nanosec)
    nan = (math.nan, math.nan)
    if sec < 0 or not 0 <= nanosec < 1_000_000_000:
        return RawObservation(log_time_ns, log_time_ns, data, nan, False, ())
    fields = [Field(str(f.name), int(f.offset), int(f.datatype)) for f in msg.fields]
    ids, uv, _ = unpack_detections(fields, int(msg.point_step), int(msg.width),
                                   int(msg.height), int(msg.row_step), bool(msg.is_bigendian),
                                   bytes(msg.data))
    points = tuple((int(i), float(p[0]), float(p[1])) for i, p in zip(ids, uv, strict=True))
    return RawObservation(log_time_ns, sec * 1_000_000_000 + nanosec, data, nan, True, points)


def replay_topic(path: Path | str, topic: str = '') -> tuple[str, bool]:
    """``(topic, multi_target)`` that :func:`read_observation_bag` would read, from the bag's
    connections only (no message is read, no CRC checked).

    Raises:
        BagError: If the bag cannot be opened or has no such topic of a known type.
    """
    try:
        with Reader(Path(path)) as reader:
            types = {c.topic: c.msgtype for c in reader.connections}
    except (ReaderError, OSError, UnicodeDecodeError, RecursionError) as exc:
        msg = f'cannot read bag {path}: {exc}'
        raise BagError(msg) from exc
    for name in (topic,) if topic else AUTO_TOPICS:
        if types.get(name) in (OBSERVATION_TYPE, DETECTIONS_TYPE):
            return name, types[name] == DETECTIONS_TYPE
    msg = f'bag {path} has no observation or detection topic {topic or AUTO_TOPICS}'
    raise BagError(msg)


def read_observation_bag(path: Path | str, topic: str = '') -> ObservationBag:
    """Read and validate the observation topic of a rosbag2 (mcap or sqlite3).

    The CRCs are checked first (:func:`verify_bag`), so no corrupt byte reaches a metric.

    Args:
        path: The bag.
        topic: The observation topic (PointStamped) or detection topic (PointCloud2); empty =
            the first of :data:`AUTO_TOPICS` that the bag has.

    Raises:
        BagError: Naming the bag, if it cannot be read, fails a CRC check, lacks ``topic``,
            carries another type on it, has no message on it, or holds a message that does
            not deserialise (or a cloud that breaks the detection layout).
    """
    path = Path(path)
    if not path.exists():
        msg = f'bag {path} does not exist'
        raise BagError(msg)
    reports = verify_bag(path)
    try:
        with Reader(path) as reader:
            present = {c.topic for c in reader.connections}
            wanted = (topic,) if topic else AUTO_TOPICS
            topic = next((t for t in wanted if t in present), topic)
            connections = [c for c in reader.connections if c.topic == topic]
            if not connections:
                known = ', '.join(sorted(present)) or 'none'
                names = ' or '.join(repr(t) for t in wanted)
                msg = f'bag {path} has no topic {names} (topics: {known})'
                raise BagError(msg)
            types = sorted({c.msgtype for c in connections})
            if types not in ([OBSERVATION_TYPE], [DETECTIONS_TYPE]):
                msg = (f'bag {path}: topic {topic!r} carries {", ".join(types)}, '
                       f'expected {OBSERVATION_TYPE} (or a {DETECTIONS_TYPE} of detections)')
                raise BagError(msg)
            msgtype = types[0]
            decode = _detections if msgtype == DETECTIONS_TYPE else _observation
            qos: list[Qos] = []
            for conn in connections:
                qos.extend(getattr(conn.ext, 'offered_qos_profiles', []) or [])
            messages = []
            for _, log_time, raw in reader.messages(connections=connections):
                data = bytes(raw)
                try:
                    msg_obj: Any = TYPESTORE.deserialize_cdr(data, msgtype)
                    messages.append(decode(int(log_time), msg_obj, data))
                except Exception as exc:  # rosbags raises assorted errors on truncated CDR
                    msg = (f'bag {path}: message at log time {log_time} ns on {topic!r} is '
                           f'not a valid {msgtype}: {exc}')
                    raise BagError(msg) from exc
            markers = []
            seq_conns = [c for c in reader.connections
                         if c.topic == SEQUENCE_TOPIC and c.msgtype == SEQUENCE_TYPE]
            if seq_conns:
                for _, log_time, raw in reader.messages(connections=seq_conns):
                    name: Any = TYPESTORE.deserialize_cdr(bytes(raw), SEQUENCE_TYPE)
                    markers.append((int(log_time), str(name.data)))
            info_conns = [c for c in reader.connections if c.msgtype == CAMERA_INFO_TYPE]
            infos = ([(int(log_time), conn.topic, bytes(raw)) for conn, log_time, raw
                      in reader.messages(connections=info_conns)] if info_conns else [])
            custom = dict(getattr(reader.storage.metadata, 'custom', None) or {})
    except (ReaderError, OSError) as exc:
        msg = f'cannot read bag {path}: {exc}'
        raise BagError(msg) from exc
    except (UnicodeDecodeError, RecursionError) as exc:  # rosbags lets these through
        msg = (f'cannot read bag {path}: its metadata.yaml (or a message) is not readable '
               f'text: {" ".join(str(exc).split())}')
        raise BagError(msg) from exc
    _check_sequence_table(path, reports, custom)
    if not messages:
        msg = f'bag {path} has no message on {topic!r}'
        raise BagError(msg)
    invalid = sum(not m.valid_stamp for m in messages)
    if invalid:
        LOG.warning('bag %s: %d observation(s) with a malformed header stamp; replayed as '
                    'recorded, scored as absent frames', path, invalid)
    LOG.debug('read %d observations from %s', len(messages), path)
    return ObservationBag(path, topic, msgtype, tuple(qos), tuple(messages), custom,
                          tuple(markers), tuple(infos))
