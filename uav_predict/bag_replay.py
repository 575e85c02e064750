"""Reading a bag's observation topic for replay, and scoring what a live predictor made of it.

Pure core (rosbags + numpy, no rclpy): the evaluator node publishes
:attr:`RawObservation.data` unchanged and collects the predictions by stamp; this module cuts
the protocol's windows from :func:`replayed_sequences` (which rebuilds the per-sequence tracks
exactly as the converter, :mod:`uav_predict.bag_convert`, laid them out: the sequence table in
``custom_data``, else the ``/uav/sequence`` markers, else the whole topic as one sequence named
after the bag), matches each window to the prediction stamped with its last observed frame, and
scores them with the same :mod:`uav_predict.metrics` code as ``uav-predict evaluate``.

Either form of the track contract is replayed (docs/ROS_INTERFACE.md): per target, one
``geometry_msgs/PointStamped`` topic (``/uav/observation``), or per camera frame, one detection
``sensor_msgs/PointCloud2`` topic (``/camera/detections``, written by ``--multi-target``). The
form is the recorded type of the topic; without a topic named, ``/uav/observation`` is read if
the bag has it, else ``/camera/detections``. In the multi-target form a sequence is one target
id (the table's ``target_id``; without a table every id is a sequence, named
``<bag>#<id>``), and its predictions are keyed by ``(id, stamp)``.

Integrity: before a bag's data is used, :func:`verify_bag` checks every CRC-32 its mcap files
carry (each chunk, the data section, the summary; see :mod:`uav_synth.mcap_crc`) and that the
sequence table in ``metadata.yaml`` equals the CRC-protected copy inside the mcap file. A
mismatch is a one-line :class:`~uav_predict.errors.BagError` naming the bag, the file and the
bad chunk. Bags without CRCs (written by other tools, or sqlite3 bags) are read with a warning.
"""

from __future__ import annotations

# uav_predict.metrics and .report are imported where they are used: they load scipy.stats and
# matplotlib (seconds), which validating a bag must not wait for.
import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from rosbags.interfaces import Qos
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError

from uav_predict.bag_convert import (
    CAMERA_INFO_TYPE,
    DETECTIONS_TOPIC,
    DETECTIONS_TYPE,
    OBSERVATION_TOPIC,
    OBSERVATION_TYPE,
    SEQUENCE_TOPIC,
    SEQUENCE_TYPE,
    SEQUENCES_KEY,
    TYPESTORE,
)
from uav_predict.data.windows import HORIZONS, WindowConfig, Windows, cut_windows
from uav_predict.errors import BagError, EvaluationError
from uav_predict.predictors.base import Prediction
from uav_synth.cloud_layout import Field, unpack_detections
from uav_synth.errors import excerpt
from uav_synth.files import atomic_write_text
from uav_synth.mcap_crc import CrcReport, McapCrcError, verify_crcs

if TYPE_CHECKING:
    from uav_predict.metrics import CalibrationRow, MetricRow

LOG = logging.getLogger(__name__)

#: The topics read when none is named, in this order.
AUTO_TOPICS = (OBSERVATION_TOPIC, DETECTIONS_TOPIC)
#: Key of a multi-target prediction: ``(target id, header stamp ns)``.
TargetStamp = tuple[int, int]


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
class ReplayedSequence:
    """One sequence of a bag, shaped like :class:`uav_predict.annotations.AnnotatedSequence`.

    Attributes:
        name: Sequence name.
        centers_px: ``[F, 2]`` px observations, NaN where absent.
        image_size_px: ``(w, h)`` px, ``(0, 0)`` when the bag does not say.
        source: The bag.
        stamps_ns: ``[F]`` header stamps of the frames, ns.
        first_index: Index of frame 0 in :attr:`ObservationBag.messages`.
        target_id: The detection id of the sequence (multi-target form), else None.
    """

    name: str
    centers_px: np.ndarray
    image_size_px: tuple[int, int]
    source: Path
    stamps_ns: np.ndarray
    first_index: int
    target_id: int | None = None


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


def _table(bag: ObservationBag) -> list[dict[str, Any]] | None:
    raw = bag.custom_data.get(SEQUENCES_KEY)
    if raw is None:
        return None
    try:
        table = json.loads(raw)
        if not isinstance(table, list):
            raise TypeError('not a list')
        return [dict(row) for row in table]
    except (TypeError, ValueError, RecursionError) as exc:  # RecursionError: nested 100k deep
        msg = f'bag {bag.path}: custom_data {SEQUENCES_KEY!r} is not a sequence table: {exc}'
        raise BagError(msg) from exc


def replayed_sequences(bag: ObservationBag) -> list[ReplayedSequence]:
    """The bag's observations split into sequences, as the converter laid them out.

    With the converter's sequence table, each sequence is its ``frames`` messages from its
    first stamp (the closing NaN is dropped, so the tracks equal the annotations). Else the
    ``/uav/sequence`` markers split the topic by log time; else it is one sequence.

    Detection clouds (multi-target form): a table row's track is the point of its
    ``target_id`` in each of its frames (NaN where the id is absent or lost); without a table
    every id is one sequence (``<bag>#<id>``) from its first to its last cloud.

    Raises:
        BagError: If the sequence table does not match the observations.
    """
    stamps = bag.stamps_ns  # [M] ns
    uv = bag.uv_px  # [M, 2] px
    out: list[ReplayedSequence] = []
    table = _table(bag)
    if bag.multi_target and table is None:
        return _sequences_by_id(bag, stamps)
    if table is not None:
        for row in table:
            try:
                name, start_ns, frames = str(row['name']), int(row['start_ns']), int(row['frames'])
                size = (int(row.get('width_px', 0)), int(row.get('height_px', 0)))
                target_id = int(row['target_id']) if bag.multi_target else None
            except (KeyError, TypeError, ValueError) as exc:
                msg = (f'bag {bag.path}: malformed row {excerpt(row)} in {SEQUENCES_KEY!r}: '
                       f'{excerpt(str(exc))}')
                raise BagError(msg) from exc
            first = int(np.searchsorted(stamps, start_ns))
            if first + frames > len(stamps) or (frames and stamps[first] != start_ns):
                msg = (f'bag {bag.path}: sequence {excerpt(name)} ({frames} frames from '
                       f'{start_ns} ns) does not match the observations on {bag.topic!r}')
                raise BagError(msg)
            track = (uv[first:first + frames].copy() if target_id is None
                     else _track_of(bag, target_id, first, first + frames))
            out.append(ReplayedSequence(name, track, size, bag.path,
                                        stamps[first:first + frames].copy(), first, target_id))
        return out
    log_times = np.array([m.log_time_ns for m in bag.messages], dtype=np.int64)
    markers = list(bag.sequence_markers) or [(int(log_times[0]), bag.path.name)]
    bounds = [int(np.searchsorted(log_times, t)) for t, _ in markers] + [len(log_times)]
    for (_, name), lo, hi in zip(markers, bounds[:-1], bounds[1:], strict=True):
        if hi > lo:
            out.append(ReplayedSequence(name, uv[lo:hi].copy(), (0, 0), bag.path,
                                        stamps[lo:hi].copy(), lo))
    return out


def _track_of(bag: ObservationBag, target_id: int, lo: int, hi: int) -> np.ndarray:
    """``[hi - lo, 2]`` px: target ``target_id`` in clouds ``lo .. hi - 1`` (NaN if absent)."""
    track = np.full((hi - lo, 2), np.nan)
    for k, message in enumerate(bag.messages[lo:hi]):
        for i, u, v in message.detections or ():
            if i == target_id:
                track[k] = u, v
    return track


def _sequences_by_id(bag: ObservationBag, stamps: np.ndarray) -> list[ReplayedSequence]:
    """One sequence per detection id, in order of first appearance."""
    spans: dict[int, list[int]] = {}
    for k, message in enumerate(bag.messages):
        for i, _, _ in message.detections or ():
            spans.setdefault(i, [k, k])[1] = k
    return [ReplayedSequence(f'{bag.path.name}#{i}', _track_of(bag, i, lo, hi + 1), (0, 0),
                             bag.path, stamps[lo:hi + 1].copy(), lo, i)
            for i, (lo, hi) in spans.items()]


def prediction_key(sequence: ReplayedSequence, stamp_ns: int) -> int | TargetStamp:
    """The key of a window's prediction: its stamp, or ``(target id, stamp)`` for a
    multi-target sequence."""
    if sequence.target_id is None:
        return int(stamp_ns)
    return (sequence.target_id, int(stamp_ns))


@dataclass(frozen=True)
class ReplayScore:
    """The result of scoring a replay.

    Attributes:
        windows: Every protocol window cut from the replayed observations.
        stamps_ns: ``[W]`` stamp of each window's last observed frame (the prediction's stamp).
        predicted: ``[W]`` bool, True where a prediction with that stamp arrived.
        rows: Metrics over the predicted windows (same rows as ``uav-predict evaluate``).
        calibration: Their calibration curves (same rows as ``calibration.csv`` there).
    """

    windows: Windows
    stamps_ns: np.ndarray
    predicted: np.ndarray
    rows: tuple[MetricRow, ...]
    calibration: tuple[CalibrationRow, ...] = ()

    @property
    def missing(self) -> int:
        """Windows without a prediction."""
        return int((~self.predicted).sum())


def window_stamps(sequences: list[ReplayedSequence], windows: Windows) -> np.ndarray:
    """``[W]`` stamp (ns) of the last observed frame of every window."""
    by_name = {s.name: s for s in sequences}
    observed = windows.observed_px.shape[1]
    return np.array([int(by_name[str(name)].stamps_ns[int(start) + observed - 1])
                     for name, start in zip(windows.sequence, windows.start_frame, strict=True)],
                    dtype=np.int64)


def _stack(predictions: list[Prediction]) -> Prediction:
    """One ``[W, N, K, 2]`` prediction from ``B = 1`` ones (K padded with zero weights)."""
    N = min(p.horizon for p in predictions)
    K = max(p.components for p in predictions)
    means, covs, weights = [], [], []
    for p in predictions:
        pad = K - p.components
        mean, cov, weight = p.mean_px[:, :N], p.cov_px2[:, :N], p.weight[:, :N]
        if pad:
            # copies of component 0 at weight 0 leave the mixture (and every metric) unchanged
            mean = np.concatenate([mean, np.repeat(mean[:, :, :1], pad, axis=2)], axis=2)
            cov = np.concatenate([cov, np.repeat(cov[:, :, :1], pad, axis=2)], axis=2)
            weight = np.concatenate([weight, np.zeros((1, N, pad))], axis=2)
        means.append(mean)
        covs.append(cov)
        weights.append(weight)
    return Prediction(np.concatenate(means), np.concatenate(covs), np.concatenate(weights))


def score_replay(sequences: list[ReplayedSequence],
                 predictions: dict[int, Prediction] | dict[TargetStamp, Prediction],
                 model: str, window_config: WindowConfig | None = None,
                 horizons: tuple[int, ...] = HORIZONS) -> ReplayScore:
    """Score the predictions a live predictor published for a replayed bag.

    Args:
        sequences: The bag's sequences (:func:`replayed_sequences`).
        predictions: ``B = 1`` predictions keyed by their header stamp, ns, or by ``(target
            id, stamp)`` for multi-target sequences (:func:`prediction_key`).
        model: The ``model`` column of the metrics.
        window_config: The window protocol (default 8 observed + 12 future, stride 5).
        horizons: Frames after the last observation to score.

    Raises:
        EvaluationError: If the bag yields no window, or no window has a prediction: metrics
            over zero windows are never reported.
    """
    from uav_predict.metrics import score_predictions

    config = window_config or WindowConfig()
    windows = cut_windows(sequences, observed=config.observed, future=config.future,
                          stride=config.stride, clean_threshold_px=config.clean_threshold_px)
    if len(windows) == 0:
        names = ', '.join(s.name for s in sequences)
        msg = (f'no evaluation window ({config.length} consecutive frames) in the replayed '
               f'sequences {names}')
        raise EvaluationError(msg)
    stamps = window_stamps(sequences, windows)
    by_name = {s.name: s for s in sequences}
    keys = [prediction_key(by_name[str(name)], int(t))
            for name, t in zip(windows.sequence, stamps, strict=True)]
    table: dict[Any, Prediction] = dict(predictions)
    predicted = np.array([key in table for key in keys], dtype=bool)
    if not predicted.any():
        msg = (f'{model}: none of the {len(windows)} windows received a prediction '
               '(is the predictor running and subscribed to the replayed topic?)')
        raise EvaluationError(msg)
    chosen = windows.select(predicted)
    stacked = _stack([table[key] for key, ok in zip(keys, predicted, strict=True) if ok])
    calibration: list[CalibrationRow] = []
    rows = score_predictions(model, stacked, chosen.future_px, chosen.clean, horizons,
                             calibration=calibration, keys=chosen.keys())
    return ReplayScore(windows, stamps, predicted, tuple(rows), tuple(calibration))


def write_replay_report(out_dir: Path | str, score: ReplayScore, *, model: str,
                        bag: Path | str) -> list[Path]:
    """Write ``metrics.csv``, ``metrics.md``, ``calibration.csv`` and ``missing.csv``
    (atomically) into ``out_dir``.

    ``missing.csv`` lists every window without a prediction (header only when none is
    missing), and ``metrics.md`` says how many there were.
    """
    from uav_predict.evaluation_figures import metrics_markdown
    from uav_predict.metrics import CALIBRATION_COLUMNS, rows_to_csv

    out_dir = Path(out_dir)
    predicted = int(score.predicted.sum())
    notes = [f'live replay of {bag}', f'{len(score.windows)} windows, {predicted} predicted, '
             f'{score.missing} without a prediction (see missing.csv)']
    lines = ['sequence,start_frame,stamp_ns']
    for i in np.flatnonzero(~score.predicted):
        lines.append(f'{score.windows.sequence[i]},{int(score.windows.start_frame[i])},'
                     f'{int(score.stamps_ns[i])}')
    return [
        atomic_write_text(out_dir / 'metrics.csv', rows_to_csv(score.rows)),
        atomic_write_text(out_dir / 'calibration.csv',
                          rows_to_csv(score.calibration, CALIBRATION_COLUMNS)),
        atomic_write_text(out_dir / 'metrics.md',
                          metrics_markdown(score.rows, title=f'Live evaluation: {model}',
                                           notes=notes)),
        atomic_write_text(out_dir / 'missing.csv', '\n'.join(lines) + '\n'),
    ]
