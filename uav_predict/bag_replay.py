"""The sequences of a replayed bag, and scoring what a live predictor made of them.

Pure core (rosbags + numpy, no rclpy): the evaluator node publishes the recorded observations
(:func:`uav_common.bag_reader.read_observation_bag`, which checks the bag's CRCs first)
unchanged and collects the predictions by stamp; this module cuts the protocol's windows from
:func:`replayed_sequences` (which rebuilds the per-sequence tracks exactly as the converter,
:mod:`uav_predict.bag_convert`, laid them out: the sequence table in ``custom_data``, else the
``/uav/sequence`` markers, else the whole topic as one sequence named after the bag), matches
each window to the prediction stamped with its last observed frame, and scores them with the
same :mod:`uav_predict.metrics` code as ``uav-predict evaluate``.

Either form of the track contract is replayed (docs/ROS_INTERFACE.md): per target, one
``geometry_msgs/PointStamped`` topic (``/uav/observation``), or per camera frame, one detection
``sensor_msgs/PointCloud2`` topic (``/camera/detections``, written by ``--multi-target``). In the
multi-target form a sequence is one target id (the table's ``target_id``; without a table every
id is a sequence, named ``<bag>#<id>``), and its predictions are keyed by ``(id, stamp)``.
"""

from __future__ import annotations

# uav_predict.metrics and .report are imported where they are used: they load scipy.stats and
# matplotlib (seconds), which validating a bag must not wait for.
import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from uav_common.bag_reader import ObservationBag
from uav_common.bags import SEQUENCES_KEY
from uav_common.errors import BagError, excerpt
from uav_common.files import atomic_write_text
from uav_predict.data.windows import HORIZONS, WindowConfig, Windows, cut_windows
from uav_predict.errors import EvaluationError
from uav_predict.predictors.base import Prediction, stack_predictions

if TYPE_CHECKING:
    from uav_predict.metrics import CalibrationRow, MetricRow

LOG = logging.getLogger(__name__)

#: Key of a multi-target prediction: ``(target id, header stamp ns)``.
TargetStamp = tuple[int, int]


@dataclass(frozen=True)
class ReplayedSequence:
    """One sequence of a bag, shaped like :class:`uav_predict.data.annotations.AnnotatedSequence`.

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
            _restore_hidden(bag, row, track)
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


def _restore_hidden(bag: ObservationBag, row: dict[str, Any], track: np.ndarray) -> None:
    """Put the truth of the detections the converter hid (the row's ``hidden``) back into
    ``track``: the windows and their scores are those without misses.

    Raises:
        BagError: On a malformed ``hidden`` list.
    """
    try:
        for frame, u, v in row.get('hidden', ()):
            track[int(frame)] = float(u), float(v)
    except (TypeError, ValueError, IndexError) as exc:
        msg = (f'bag {bag.path}: malformed hidden detections of {excerpt(str(row.get("name")))} '
               f'in {SEQUENCES_KEY!r}: {excerpt(str(exc))}')
        raise BagError(msg) from exc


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


def window_end_stamps(bag: ObservationBag, window_config: WindowConfig | None = None
                      ) -> set[int]:
    """The stamps of every window's last observed frame: an answer is due there even when
    the frame's detection is missed (the track coasts). Empty for a bag whose sequences
    cannot be read (scoring then says why)."""
    config = window_config or WindowConfig()
    try:
        sequences = replayed_sequences(bag)
    except BagError:
        return set()
    windows = _windows(sequences, config)
    return set(window_stamps(sequences, windows).tolist()) if len(windows) else set()


def _windows(sequences: list[ReplayedSequence], config: WindowConfig) -> Windows:
    return cut_windows(sequences, observed=config.observed, future=config.future,
                       stride=config.stride, clean_threshold_px=config.clean_threshold_px)


def _stack(predictions: list[Prediction]) -> Prediction:
    """One ``[W, N, K, 2]`` prediction from ``B = 1`` ones (the shortest horizon; K padded
    with zero weights, which leaves every mixture and metric unchanged)."""
    N = min(p.horizon for p in predictions)
    return stack_predictions([Prediction(p.mean_px[:, :N], p.cov_px2[:, :N], p.weight[:, :N])
                              for p in predictions])


def score_replay(sequences: list[ReplayedSequence],
                 predictions: dict[int, Prediction] | dict[TargetStamp, Prediction],
                 model: str, window_config: WindowConfig | None = None,
                 horizons: tuple[int, ...] = HORIZONS,
                 from_model: dict[int, bool] | dict[TargetStamp, bool] | None = None
                 ) -> ReplayScore:
    """Score the predictions a live predictor published for a replayed bag.

    Args:
        sequences: The bag's sequences (:func:`replayed_sequences`).
        predictions: ``B = 1`` predictions keyed by their header stamp, ns, or by ``(target
            id, stamp)`` for multi-target sequences (:func:`prediction_key`).
        model: The ``model`` column of the metrics.
        window_config: The window protocol (default 8 observed + 12 future, stride 5).
        horizons: Frames after the last observation to score.
        from_model: Whether the learned model made each prediction (same keys), for the
            ``model_share`` column; None: a classical predictor (share 0).

    Raises:
        EvaluationError: If the bag yields no window, or no window has a prediction: metrics
            over zero windows are never reported.
    """
    from uav_predict.metrics import score_predictions

    config = window_config or WindowConfig()
    windows = _windows(sequences, config)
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
    made_by: dict[Any, bool] = dict(from_model or {})
    share = (None if from_model is None else
             np.array([bool(made_by.get(key, False)) for key, ok in zip(keys, predicted,
                                                                         strict=True) if ok]))
    rows = score_predictions(model, stacked, chosen.future_px, chosen.clean, horizons,
                             calibration=calibration, keys=chosen.keys(), from_model=share)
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


def missing_summary(observations: int, windows: int, total: int) -> str:
    """The warning about missing predictions: ``observations`` finite observations got none,
    which leaves ``windows`` of the ``total`` windows (those listed in missing.csv) unscored.

    Only a window's last observed frame carries its prediction, so an observation without
    one costs a window only if it ends a window's observed part.
    """
    text = f'{observations} observation(s) got no prediction; '
    if windows == 0:
        return text + (f'none of them ends the observed part of a window, so all {total} '
                       'windows are scored (missing.csv lists none)')
    return text + (f'{windows} of the {total} windows end on one: they are listed in '
                   'missing.csv and left out of the metrics')
