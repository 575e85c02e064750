"""Reading a bag's observation topic for replay: raw CDR bytes, stamps, type name, sequences.

Pure core (rosbags, no rclpy): the evaluator node publishes :attr:`RawObservation.data`
unchanged, and cuts the evaluation windows from :func:`replayed_sequences`, which rebuilds the
per-sequence tracks exactly as the converter (:mod:`uav_predict.bag_convert`) laid them out
(the sequence table in ``custom_data``, else the ``/uav/sequence`` markers, else the whole
topic as one sequence named after the bag).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.interfaces import Qos
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError

from uav_predict.bag_convert import (
    OBSERVATION_TOPIC,
    OBSERVATION_TYPE,
    SEQUENCE_TOPIC,
    SEQUENCE_TYPE,
    SEQUENCES_KEY,
    TYPESTORE,
)
from uav_predict.errors import BagError

LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class RawObservation:
    """One recorded observation message.

    Attributes:
        log_time_ns: When the recorder logged it (bag time), ns.
        stamp_ns: Its ``header.stamp``, ns (what the predictor stamps its outputs with).
        data: The serialised message exactly as recorded (CDR with encapsulation header).
        uv_px: ``(u, v)`` px from ``point.x, point.y``; NaN when the target was not seen.
    """

    log_time_ns: int
    stamp_ns: int
    data: bytes
    uv_px: tuple[float, float]


@dataclass(frozen=True)
class ReplayedSequence:
    """One sequence of a bag, shaped like :class:`uav_predict.annotations.AnnotatedSequence`.

    Attributes:
        name: Sequence name.
        centers_px: ``[F, 2]`` px observations, NaN where absent.
        image_size_px: ``(w, h)`` px, ``(0, 0)`` when the bag does not say.
        source: The bag.
        stamps_ns: ``[F]`` header stamps of the frames, ns.
        first_index: Index of frame 0 in :attr:`ObservationBag.messages`.
    """

    name: str
    centers_px: np.ndarray
    image_size_px: tuple[int, int]
    source: Path
    stamps_ns: np.ndarray
    first_index: int


@dataclass(frozen=True)
class ObservationBag:
    """The observation topic of one bag.

    Attributes:
        path: The bag folder.
        topic: The topic read.
        msgtype: Its ROS type name (``geometry_msgs/msg/PointStamped``).
        qos: The QoS profiles the recorder saw offered (may be empty).
        messages: Every message on the topic, in log-time order.
        custom_data: The bag metadata's ``custom_data``.
        sequence_markers: ``(log_time_ns, name)`` of every ``/uav/sequence`` message.
    """

    path: Path
    topic: str
    msgtype: str
    qos: tuple[Qos, ...]
    messages: tuple[RawObservation, ...]
    custom_data: dict[str, str]
    sequence_markers: tuple[tuple[int, str], ...]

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


def read_observation_bag(path: Path | str, topic: str = OBSERVATION_TOPIC) -> ObservationBag:
    """Read and validate the observation topic of a rosbag2 (mcap or sqlite3).

    Raises:
        BagError: Naming the bag, if it cannot be read, lacks ``topic``, carries another type
            on it, has no message on it, or holds a message that does not deserialise.
    """
    path = Path(path)
    if not path.exists():
        msg = f'bag {path} does not exist'
        raise BagError(msg)
    try:
        with Reader(path) as reader:
            connections = [c for c in reader.connections if c.topic == topic]
            if not connections:
                known = ', '.join(sorted({c.topic for c in reader.connections})) or 'none'
                msg = f'bag {path} has no topic {topic!r} (topics: {known})'
                raise BagError(msg)
            types = sorted({c.msgtype for c in connections})
            if types != [OBSERVATION_TYPE]:
                msg = (f'bag {path}: topic {topic!r} carries {", ".join(types)}, '
                       f'expected {OBSERVATION_TYPE}')
                raise BagError(msg)
            qos: list[Qos] = []
            for conn in connections:
                qos.extend(getattr(conn.ext, 'offered_qos_profiles', []) or [])
            messages = []
            for _, log_time, raw in reader.messages(connections=connections):
                data = bytes(raw)
                try:
                    msg_obj: Any = TYPESTORE.deserialize_cdr(data, OBSERVATION_TYPE)
                except Exception as exc:  # rosbags raises assorted errors on truncated CDR
                    msg = (f'bag {path}: message at log time {log_time} ns on {topic!r} is '
                           f'not a valid {OBSERVATION_TYPE}: {exc}')
                    raise BagError(msg) from exc
                messages.append(RawObservation(int(log_time), _stamp_ns(msg_obj.header), data,
                                               (float(msg_obj.point.x),
                                                float(msg_obj.point.y))))
            markers = []
            seq_conns = [c for c in reader.connections
                         if c.topic == SEQUENCE_TOPIC and c.msgtype == SEQUENCE_TYPE]
            if seq_conns:
                for _, log_time, raw in reader.messages(connections=seq_conns):
                    name: Any = TYPESTORE.deserialize_cdr(bytes(raw), SEQUENCE_TYPE)
                    markers.append((int(log_time), str(name.data)))
            custom = dict(getattr(reader.storage.metadata, 'custom', None) or {})
    except (ReaderError, OSError) as exc:
        msg = f'cannot read bag {path}: {exc}'
        raise BagError(msg) from exc
    if not messages:
        msg = f'bag {path} has no message on {topic!r}'
        raise BagError(msg)
    LOG.debug('read %d observations from %s', len(messages), path)
    return ObservationBag(path, topic, OBSERVATION_TYPE, tuple(qos), tuple(messages), custom,
                          tuple(markers))


def _table(bag: ObservationBag) -> list[dict[str, Any]] | None:
    raw = bag.custom_data.get(SEQUENCES_KEY)
    if raw is None:
        return None
    try:
        table = json.loads(raw)
        if not isinstance(table, list):
            raise TypeError('not a list')
        return [dict(row) for row in table]
    except (TypeError, ValueError) as exc:
        msg = f'bag {bag.path}: custom_data {SEQUENCES_KEY!r} is not a sequence table: {exc}'
        raise BagError(msg) from exc


def replayed_sequences(bag: ObservationBag) -> list[ReplayedSequence]:
    """The bag's observations split into sequences, as the converter laid them out.

    With the converter's sequence table, each sequence is its ``frames`` messages from its
    first stamp (the closing NaN is dropped, so the tracks equal the annotations). Else the
    ``/uav/sequence`` markers split the topic by log time; else it is one sequence.

    Raises:
        BagError: If the sequence table does not match the observations.
    """
    stamps = bag.stamps_ns  # [M] ns
    uv = bag.uv_px  # [M, 2] px
    out: list[ReplayedSequence] = []
    table = _table(bag)
    if table is not None:
        for row in table:
            try:
                name, start_ns, frames = str(row['name']), int(row['start_ns']), int(row['frames'])
                size = (int(row.get('width_px', 0)), int(row.get('height_px', 0)))
            except (KeyError, TypeError, ValueError) as exc:
                msg = f'bag {bag.path}: malformed row {row!r} in {SEQUENCES_KEY!r}: {exc}'
                raise BagError(msg) from exc
            first = int(np.searchsorted(stamps, start_ns))
            if first + frames > len(stamps) or (frames and stamps[first] != start_ns):
                msg = (f'bag {bag.path}: sequence {name!r} ({frames} frames from {start_ns} ns) '
                       f'does not match the observations on {bag.topic!r}')
                raise BagError(msg)
            out.append(ReplayedSequence(name, uv[first:first + frames].copy(), size, bag.path,
                                        stamps[first:first + frames].copy(), first))
        return out
    log_times = np.array([m.log_time_ns for m in bag.messages], dtype=np.int64)
    markers = list(bag.sequence_markers) or [(int(log_times[0]), bag.path.name)]
    bounds = [int(np.searchsorted(log_times, t)) for t, _ in markers] + [len(log_times)]
    for (_, name), lo, hi in zip(markers, bounds[:-1], bounds[1:], strict=True):
        if hi > lo:
            out.append(ReplayedSequence(name, uv[lo:hi].copy(), (0, 0), bag.path,
                                        stamps[lo:hi].copy(), lo))
    return out
