"""Online multi-track prediction core: per-track state and one batched model call per step.

The predictor node is a thin shell around :class:`Tracker`, which imports no ROS.

Every input key (a topic, or a target id of a multi-target topic) carries one target at a
time. A missed detection (NaN, or an id absent from its multi-target frame) does not end the
track: it coasts, with a forecast for the missed frame, for up to ``max_coast_frames`` frames
in a row. An explicit end, a malformed observation (counted in
:attr:`TrackerStats.invalid_observations`) or one miss too many ends its key's track; a stamp
not later than the previous one, or later by more than ``max_gap_s``, starts a new one. Tracks
of a multi-target group idle for ``track_timeout_s`` are evicted without changing any
prediction, so a replay equals an offline run; at most ``max_tracks`` live at once. The rules
in full: docs/ROS_INTERFACE.md ("Track contract").

Each track keeps its last frames (NaN rows: missed) as rows of one array. :meth:`Tracker.step`
predicts for every valid observation and miss: tracks with at least ``model.min_observations``
frames in *one* ``model.predict`` call, shorter ones (and tracks in a camera whose image frame a
``position_input`` model lacks, see :meth:`Tracker.set_image_frame`) with the fallback
Kalman filter. A coasting track's window is the frames up to its last detection plus those it
coasted (:mod:`uav_predict.predictors.gaps`). A model that raises or returns non-finite values
is replaced by the fallback for that batch; nothing non-finite is ever returned (such a
prediction is dropped and counted in :attr:`TrackerStats.dropped_predictions`; guarded calls:
:mod:`uav_predict.predictor_calls`).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np

from uav_predict.camera_frames import CameraFrames
from uav_predict.data.annotations import MAX_COORDINATE_PX
from uav_predict.predictor_calls import PredictorCalls
from uav_predict.predictors.base import Predictor
from uav_predict.self_scoring.config import SelfScoringConfig
from uav_predict.self_scoring.online import SelfScoring, new_scoring
from uav_predict.self_scoring.report import CameraScore
from uav_predict.track_types import (
    BAD_STAMP,
    BEYOND,
    END_REASON,
    ENDED,
    NOT_SEEN,
    VALID,
    Observation,
    PredictionBatch,
    TrackerConfig,
    TrackerStats,
    TrackPrediction,
    classify_positions,
    observation_arrays,
)
from uav_predict.tracker_forecasts import StepTracks, TrackerForecasts, key_rounds

LOG = logging.getLogger(__name__)
_NS_PER_S = 1_000_000_000


class Tracker(TrackerForecasts):
    """Per-key track state plus batched prediction (see the module docstring).

    Args:
        config: Gap, history, timeout and capacity settings.
        model: The main predictor, or None to use only the fallback.
        fallback: Predictor for short tracks and for model failures; must accept
            ``min_observations <= 1`` so that every valid observation gets a prediction.
        scoring: Self-scoring's settings (default: :class:`SelfScoringConfig`'s).
    """

    def __init__(self, config: TrackerConfig, model: Predictor | None,
                 fallback: Predictor, scoring: SelfScoringConfig | None = None) -> None:
        self._image_frames = CameraFrames()
        self._scoring_config = scoring
        if fallback.min_observations > 1:
            msg = (f'fallback predictor {fallback.name} needs {fallback.min_observations} '
                   'points; it must accept a single point')
            raise ValueError(msg)
        self.model = model
        self.fallback = fallback
        self.stats = TrackerStats()
        self._calls = PredictorCalls(model, fallback, self.stats)
        self._next_id = 0
        self.config = config
        self._base, self._history = self._effective_history(config)
        # Track state, one row per live track (rows are reused; see _allocate):
        self._row_of: dict[str, int] = {}  # key -> row
        self._key_of: list[str | None] = []  # row -> key (None: free)
        self._free: list[int] = []
        self._points = np.zeros((0, self._history, 2))  # [R, H, 2] px, newest last, NaN: miss
        self._length = np.zeros(0, dtype=np.int64)  # [R] frames held (<= H)
        self._count = np.zeros(0, dtype=np.int64)  # [R] frames the track has had
        self._coast = np.zeros(0, dtype=np.int64)  # [R] frames since the last detection
        self._label = np.zeros(0, dtype=np.int64)  # [R] the caller's label, -1: none
        self._last_ns = np.zeros(0, dtype=np.int64)  # [R] stamp of the newest point
        self._track_id = np.zeros(0, dtype=np.int64)  # [R]
        self._group = np.zeros(0, dtype=np.int64)  # [R] group index, -1: none
        self._group_index: dict[str, int] = {}  # group name -> index (bounded: see _gid)
        self._refusal_logged = 0
        self._at_detection = {}  # (see TrackerForecasts)
        self._scoring: SelfScoring | None = None
        self._configure_scoring(config)
        self._grow(16)

    def _configure_scoring(self, config: TrackerConfig) -> None:
        if not (config.self_scoring and self.model is not None):
            self._scoring = None
        elif self._scoring is None:
            self._scoring = new_scoring(self.model, self._scoring_config)

    def _effective_history(self, config: TrackerConfig) -> tuple[int, int]:
        """``(base, held)``: the frames a track's predictor reads while it is detected, and
        the frames kept per track (``base`` plus those it may coast)."""
        needed = self.model.min_observations if self.model is not None else 1
        base = max(config.history, needed)
        return base, base + config.max_coast_frames

    @property
    def history(self) -> int:
        """Frames kept per track (detected or missed)."""
        return self._history

    def reconfigure(self, config: TrackerConfig) -> None:
        """Use ``config`` from now on; live tracks keep their (possibly trimmed) points."""
        self.config = config
        self._base, history = self._effective_history(config)
        if history != self._history:
            R, H = self._points.shape[:2]
            points = np.zeros((R, history, 2))
            keep = min(H, history)
            points[:, history - keep:] = self._points[:, H - keep:]
            self._points = points
            self._length = np.minimum(self._length, history)
            self._history = history
        self._configure_scoring(config)

    def set_image_frame(self, frame_id: str | None, centre_px: Sequence[float],
                        width_px: float) -> None:
        """Register the image centre and width of camera ``frame_id`` (None: the default for
        every ``frame_id`` without its own).

        Raises:
            UavPredictError: If the centre is not two finite numbers or the width is not
                positive.
        """
        self._image_frames.set(frame_id, centre_px, width_px)

    def image_frame(self, frame_id: str) -> tuple[tuple[float, float], float] | None:
        """``((cx, cy), width)`` px used for tracks in camera ``frame_id``, or None."""
        return self._image_frames.get(frame_id)

    def live_tracks(self) -> dict[str, int]:
        """``{key: frames its predictor reads}`` of every live track."""
        return {key: int(min(self._length[row], self._base + self._coast[row]))
                for key, row in self._row_of.items()}

    def live_labels(self) -> list[int]:
        """The labels (see :meth:`step_frame`) of every live track."""
        return self._label[np.fromiter(self._row_of.values(), dtype=np.int64,
                                       count=len(self._row_of))].tolist()

    @property
    def live_count(self) -> int:
        """Number of live tracks."""
        return len(self._row_of)

    def camera_scores(self) -> list[CameraScore]:
        """Self-scoring's measure of each camera's forecasts so far (none when it is off)."""
        if self._scoring is None:
            return []
        return self._scoring.camera_scores()

    def reset(self) -> None:
        """End every track."""
        for key in list(self._row_of):
            self._end(key, 'reset')

    # --- track state -------------------------------------------------------------------------

    def _grow(self, capacity: int) -> None:
        old = self._length.size

        def grown(array: np.ndarray, fill: float) -> np.ndarray:
            out = np.full((capacity, *array.shape[1:]), fill, dtype=array.dtype)
            out[:old] = array
            return out

        self._points = grown(self._points, 0.0)
        self._length = grown(self._length, 0)
        self._count = grown(self._count, 0)
        self._coast = grown(self._coast, 0)
        self._label = grown(self._label, -1)
        self._last_ns = grown(self._last_ns, 0)
        self._track_id = grown(self._track_id, -1)
        self._group = grown(self._group, -1)
        self._key_of.extend([None] * (capacity - old))
        self._free.extend(range(capacity - 1, old - 1, -1))

    def _gid(self, group: str) -> int:
        """The index of ``group``; groups without live tracks are forgotten when there are
        as many groups as ``max_tracks`` (so ever-new group names cannot grow the state)."""
        index = self._group_index.get(group)
        if index is None:
            if len(self._group_index) >= self.config.max_tracks:
                used = set(self._group[np.asarray([r for r in self._row_of.values()],
                                                  dtype=np.int64)].tolist())
                self._group_index = {g: i for g, i in self._group_index.items() if i in used}
            index = max(self._group_index.values(), default=-1) + 1
            self._group_index[group] = index
        return index

    def _end(self, key: str, reason: str) -> None:
        row = self._row_of.pop(key, None)
        if row is None:
            return
        track_id = int(self._track_id[row])
        self._at_detection.pop(track_id, None)
        if self._scoring is not None:
            self._scoring.end_track(track_id)
        self.stats.tracks_ended[reason] += 1
        LOG.debug('track %d of %s ended (%s) after %d points', track_id, key, reason,
                  int(self._length[row]))
        self._key_of[row] = None
        self._length[row] = 0
        self._group[row] = -1
        self._free.append(row)

    def _start(self, key: str, stamp_ns: int, group: int) -> int:
        """A fresh track of ``key``: its row, or -1 if ``max_tracks`` are alive (refused)."""
        if len(self._row_of) >= self.config.max_tracks:
            self.stats.refused_tracks += 1
            count = self.stats.refused_tracks
            if count <= 3 or count >= 2 * self._refusal_logged:
                self._refusal_logged = count
                LOG.warning('refused a new track of %s: %d tracks are alive (max_tracks); '
                            '%d refused so far', key, len(self._row_of), count)
            return -1
        if not self._free:
            self._grow(min(2 * self._length.size, max(self.config.max_tracks, 16)))
        row = self._free.pop()
        self._row_of[key] = row
        self._key_of[row] = key
        self._length[row] = 0
        self._count[row] = 0
        self._coast[row] = 0
        self._label[row] = -1
        self._last_ns[row] = stamp_ns
        self._track_id[row] = self._next_id
        self._group[row] = group
        self._next_id += 1
        self.stats.tracks_started += 1
        return row

    def _evict_rows(self, rows: np.ndarray, reason: str) -> None:
        for row in rows.tolist():
            key = self._key_of[row]
            if key is not None:
                self._end(key, reason)

    def evict_group(self, group: str) -> int:
        """End every track of multi-target ``group`` (its input went silent); returns how
        many. Counted as ``idle`` in :attr:`TrackerStats.tracks_ended`."""
        index = self._group_index.get(group)
        if index is None:
            return 0
        rows = np.flatnonzero(self._group == index)
        self._evict_rows(rows, 'idle')
        return int(rows.size)

    def evict_keys(self, keys: Sequence[str]) -> int:
        """End the tracks of ``keys`` (inputs that went silent); returns how many ended."""
        live = [key for key in keys if key in self._row_of]
        for key in live:
            self._end(key, 'idle')
        return len(live)

    def _evict_stale(self, group: int, stamp_ns: int) -> None:
        """Evict the tracks of ``group`` whose newest stamp is more than ``track_timeout_s``
        from ``stamp_ns`` (the group's newest frame; either direction: a restarted stream's
        old tracks are stale too)."""
        timeout_ns = max(self.config.track_timeout_s, self.config.max_gap_s) * _NS_PER_S
        stale = np.flatnonzero((self._group == group)
                               & (np.abs(stamp_ns - self._last_ns) > timeout_ns))
        if stale.size:
            self._evict_rows(stale, 'timeout')

    # --- observations ------------------------------------------------------------------------

    def step(self, observations: Sequence[Observation]) -> list[TrackPrediction]:
        """Apply ``observations`` in order and predict for each usable one.

        All model-ready windows are predicted in one ``model.predict`` call; shorter ones by
        the fallback, one call per length. A key may appear several times; each of its
        observations is predicted from the track as it was right after that observation. A
        NaN observation of a live track is a missed frame: the track coasts and gets a
        prediction (``coast > 0``).

        Returns:
            One entry per usable observation, in input order, except those whose prediction
            was dropped (see :attr:`TrackerStats.dropped_predictions`); every returned
            prediction is finite.
        """
        stamps, uv, status = observation_arrays(observations)
        batches = self._step([o.key for o in observations], stamps, uv,
                             [o.frame_id for o in observations], status, -1, None)
        out: list[tuple[int, TrackPrediction]] = []
        for batch in batches:
            for j, position in enumerate(batch.positions.tolist()):
                out.append((position, TrackPrediction(
                    observations[position], int(batch.track_ids[j]), int(batch.lengths[j]),
                    batch.source, batch.prediction.select(slice(j, j + 1)),
                    int(batch.coast[j]), batch.fallback)))
        out.sort(key=lambda item: item[0])
        return [made for _, made in out]

    def step_frame(self, group: str, stamp_ns: int, frame_id: str, keys: Sequence[str],
                   uv_px: np.ndarray, labels: np.ndarray | None = None
                   ) -> list[PredictionBatch]:
        """Apply one multi-target camera frame and predict for each usable target and for
        each track of ``group`` the frame missed.

        The tracks of ``group`` (the detection topic) that the frame leaves more than
        ``track_timeout_s`` behind are evicted first; then every target is one observation
        of its key and every live track of the group absent from ``keys`` a missed frame
        (it coasts, or ends after ``max_coast_frames``), all in one batch as in :meth:`step`.

        Args:
            group: The input the frame came on.
            stamp_ns: Frame time, integer nanoseconds.
            frame_id: The camera optical frame.
            keys: ``[D]`` distinct track keys of the targets.
            uv_px: ``[D, 2]`` pixel positions (NaN: the target's track ends here).
            labels: ``[D]`` integers kept with each track and returned in
                :attr:`PredictionBatch.labels` (e.g. the target ids), or None.

        Returns:
            The predictions in batches (one per predictor call that made them); their
            ``positions`` index ``keys`` and then the missed tracks.
        """
        D = len(keys)
        uv = np.asarray(uv_px, dtype=float).reshape(D, 2)
        status = np.zeros(D, dtype=np.int64)
        status[np.isnan(uv).any(axis=1)] = ENDED
        try:
            stamp = int(stamp_ns)
        except (TypeError, ValueError, OverflowError):
            stamp = 0
            status[:] = BAD_STAMP
        gid = self._gid(group)
        if status.size == 0 or status[0] != BAD_STAMP:
            self._evict_stale(gid, stamp)
        given = (np.full(D, -1, dtype=np.int64) if labels is None
                 else np.asarray(labels, dtype=np.int64).reshape(D))
        all_keys = list(keys)
        missed = self._missed_rows(gid, all_keys) if status.size == 0 or status[0] != BAD_STAMP \
            else np.zeros(0, dtype=np.int64)
        if missed.size:
            all_keys += [self._key_of[r] or '' for r in missed.tolist()]
            uv = np.concatenate([uv, np.full((missed.size, 2), np.nan)])
            status = np.concatenate([status, np.full(missed.size, NOT_SEEN, dtype=np.int64)])
            given = np.concatenate([given, self._label[missed]])
        n = len(all_keys)
        return self._step(all_keys, np.full(n, stamp, dtype=np.int64), uv, [frame_id] * n,
                          status, gid, given, received=D)

    def _missed_rows(self, group: int, keys: list[str]) -> np.ndarray:
        """The rows of ``group``'s live tracks whose key is not in ``keys``."""
        rows = np.flatnonzero(self._group == group)
        if rows.size == 0:
            return rows
        present = set(keys)
        return np.array([r for r in rows.tolist() if self._key_of[r] not in present],
                        dtype=np.int64)

    def _step(self, keys: list[str], stamps: np.ndarray, uv: np.ndarray,
              frame_ids: list[str], status: np.ndarray, group: int,
              labels: np.ndarray | None, received: int | None = None) -> list[PredictionBatch]:
        """The common body of :meth:`step` and :meth:`step_frame` (``group`` -1: none;
        ``received``: how many of ``keys`` were input, the others are missed tracks)."""
        B = len(keys)
        self.stats.observations += B if received is None else received
        if B == 0:
            return []
        status = classify_positions(uv, status)
        round_of = key_rounds(keys)
        last_round = int(round_of.max())
        # per usable observation (over all rounds, in round order)
        positions, rows_used, lengths, indices, windows_at = [], [], [], [], []
        ids, coasts = [], []
        rounds: list[np.ndarray] = []  # per round, the slice of the above it covers
        start = 0
        for r in range(last_round + 1):
            members, rows = self._apply_round(keys, np.flatnonzero(round_of == r), stamps, uv,
                                              status, group)
            if labels is not None:
                self._label[rows] = labels[members]
            n = members.size
            rounds.append(np.arange(start, start + n))
            start += n
            positions.append(members)
            rows_used.append(rows)
            lengths.append(self._length[rows].copy())
            indices.append(self._count[rows] - 1)
            coasts.append(self._coast[rows].copy())
            ids.append(self._track_id[rows])  # (a later round may reuse a freed row)
            # each round's windows are read before the next round moves the points
            windows_at.append(self._points[rows].copy() if r < last_round else None)
        if start == 0:
            return []
        position = np.concatenate(positions)
        row = np.concatenate(rows_used)
        points = (self._points[row] if len(windows_at) == 1
                  else np.concatenate([w if w is not None else self._points[r]
                                       for w, r in zip(windows_at, rows_used, strict=True)]))
        frame_of = [frame_ids[b] for b in position.tolist()]
        track = StepTracks(position, np.concatenate(ids), np.concatenate(lengths),
                        np.concatenate(indices), np.concatenate(coasts), self._label[row])
        return self._predict(track, points, frame_of, rounds)

    def _apply_round(self, keys: list[str], members: np.ndarray, stamps: np.ndarray,
                     uv: np.ndarray, status: np.ndarray, group: int
                     ) -> tuple[np.ndarray, np.ndarray]:
        """Apply the observations ``members`` (of distinct keys) to their tracks: invalid
        ones and explicit ends end their track, a miss coasts a live one (or ends it after
        ``max_coast_frames``); a stamp that goes backwards or jumps a gap ends it (and a
        detection starts a new one); the point (NaN for a miss) is appended. Returns the
        observations that were appended and the rows of their tracks."""
        rows = np.fromiter((self._row_of.get(keys[b], -1) for b in members.tolist()),
                           dtype=np.int64, count=members.size)
        st = status[members]
        missed = (st == NOT_SEEN) & (rows >= 0)
        missed &= self._coast[np.where(rows >= 0, rows, 0)] < self.config.max_coast_frames
        for b in members[(st != VALID) & ~missed].tolist():  # the track ends; nothing starts
            code = int(status[b])
            if code not in (NOT_SEEN, ENDED):
                self.stats.invalid_observations += 1
            self._end(keys[b], END_REASON[code])
            if code == BEYOND:
                self._log_rejected(keys[b], uv[b])
        ok = (st == VALID) | missed
        members, rows, missed = members[ok], rows[ok], missed[ok]
        stamp = stamps[members]
        known = rows >= 0
        last = self._last_ns[np.where(known, rows, 0)]
        backwards = known & (stamp <= last)
        gap = known & ~backwards & (stamp - last > self.config.max_gap_s * _NS_PER_S)
        for b in members[backwards].tolist():
            self._end(keys[b], 'stamp went backwards')
        for b in members[gap].tolist():
            self._end(keys[b], 'gap')
        rows = np.where(backwards | gap, -1, rows)
        for j in np.flatnonzero((rows < 0) & ~missed).tolist():
            b = int(members[j])
            rows[j] = self._start(keys[b], int(stamps[b]), group)
        accepted = rows >= 0
        members, rows, stamp = members[accepted], rows[accepted], stamp[accepted]
        # append the new points (newest last; NaN for a miss)
        self._points[rows, :-1] = self._points[rows, 1:]
        self._points[rows, -1] = uv[members]
        self._length[rows] = np.minimum(self._length[rows] + 1, self._history)
        self._count[rows] += 1
        self._coast[rows] = np.where(missed[accepted], self._coast[rows] + 1, 0)
        self._last_ns[rows] = stamp
        return members, rows

    def _log_rejected(self, key: str, uv: np.ndarray) -> None:
        count = self.stats.invalid_observations
        if count <= 3 or count % 1000 == 0:
            LOG.warning('observation on %s at %s px is beyond %g px, not an image position '
                        '(%d invalid observations so far); its track ends', key, uv.tolist(),
                        MAX_COORDINATE_PX, count)
