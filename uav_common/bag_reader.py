"""Reading a bag's observation topic back, after checking that none of it is corrupt.

:func:`read_observation_bag` reads the observation topic (PointStamped) or detection topic
(PointCloud2, the multi-target form) of a rosbag2 written to the contract of
:mod:`uav_common.bags`, with its sequence markers and camera infos. Before a bag's data is
used, :func:`verify_bag` checks every CRC its mcap files carry
(:mod:`uav_common.mcap_crc`) and that the sequence table in ``metadata.yaml`` equals the
CRC-protected copy inside the mcap file. A message with a stamp no output could carry is kept,
marked invalid, as an absent frame.

Readers: the bag replay and the live evaluator (:mod:`uav_predict.bag_replay`,
:mod:`uav_predict.ros.evaluator_node`); :func:`replay_topic` tells ``uav-launch`` which topic
that will be.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.interfaces import Qos
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError

from uav_common.bags import (
    AUTO_TOPICS,
    CAMERA_INFO_TYPE,
    DETECTIONS_TYPE,
    OBSERVATION_TYPE,
    SEQUENCE_TOPIC,
    SEQUENCE_TYPE,
    SEQUENCES_KEY,
    TYPESTORE,
)
from uav_common.cloud_layout import Field, unpack_detections
from uav_common.errors import BagError, excerpt
from uav_common.mcap_crc import CrcReport, McapCrcError, verify_crcs

LOG = logging.getLogger(__name__)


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


def _observation_connections(reader: Reader, path: Path, topic: str
                             ) -> tuple[str, list[Any]]:
    """The topic to read (``topic``, or the first of :data:`AUTO_TOPICS` the bag has) and its
    connections, all of one observation or detection type.

    Raises:
        BagError: If the bag lacks the topic or it carries another type.
    """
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
    return topic, connections


def _read_observations(reader: Reader, connections: list[Any], path: Path, topic: str,
                       msgtype: str) -> list[RawObservation]:
    """Every message on ``connections``, decoded, in log-time order.

    Raises:
        BagError: For a message that does not deserialise (or a cloud that breaks the
            detection layout).
    """
    decode = _detections if msgtype == DETECTIONS_TYPE else _observation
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
    return messages


def _sequence_markers(reader: Reader) -> list[tuple[int, str]]:
    """``(log_time_ns, name)`` of every ``/uav/sequence`` message."""
    markers = []
    seq_conns = [c for c in reader.connections
                 if c.topic == SEQUENCE_TOPIC and c.msgtype == SEQUENCE_TYPE]
    if seq_conns:
        for _, log_time, raw in reader.messages(connections=seq_conns):
            name: Any = TYPESTORE.deserialize_cdr(bytes(raw), SEQUENCE_TYPE)
            markers.append((int(log_time), str(name.data)))
    return markers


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
            topic, connections = _observation_connections(reader, path, topic)
            msgtype = connections[0].msgtype
            qos: list[Qos] = []
            for conn in connections:
                qos.extend(getattr(conn.ext, 'offered_qos_profiles', []) or [])
            messages = _read_observations(reader, connections, path, topic, msgtype)
            markers = _sequence_markers(reader)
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
