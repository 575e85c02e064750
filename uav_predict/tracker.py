"""Online multi-track prediction core: per-track state and one batched model call per step.

The predictor node (``uav_predict.ros.predictor_node``) is a thin shell around
:class:`Tracker`; this module imports no ROS and is tested without middleware.

Track contract (docs/ROS_INTERFACE.md): every input key (topic) carries one target at a time,
one observation per camera frame, stamped with the frame time. An observation ends the current
track of its key and

* starts nothing, if it is NaN or otherwise non-finite (target not seen);
* starts a new track with itself, if its stamp is not later than the previous one (time went
  backwards or repeated, e.g. a bag restarted) or later by more than ``max_gap_s``.

Each track keeps only the last ``history`` points. :meth:`Tracker.step` predicts for every
valid observation: all tracks with at least ``model.min_observations`` points go into *one*
``model.predict`` call (their last ``model.min_observations`` points, so the batch is
rectangular); shorter tracks go to the fallback predictor (the constant-velocity Kalman
filter), one call per distinct length. A model that raises or returns non-finite values is
replaced by the fallback for that batch, and the reason is logged.

A model that uses the image position (``position_input``) also needs each track's image frame
(centre and width): :meth:`Tracker.set_image_frame` registers it per camera ``frame_id`` (the
ROS node does so from ``sensor_msgs/CameraInfo``), and a default frame covers every other
``frame_id``. Tracks in a camera with no known frame go to the fallback (logged once per
``frame_id``).
"""

from __future__ import annotations

import logging
import math
from collections import Counter, deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from uav_predict.predictors.base import ImageFrames, Prediction, Predictor, uses_image_position
from uav_synth.configuration import require

LOG = logging.getLogger(__name__)
_NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class TrackerConfig:
    """Settings of :class:`Tracker`.

    Attributes:
        max_gap_s: A stamp later than the previous one of the same key by more than this ends
            the track (and starts a new one). Default: a bit over 7 frames at 30 Hz.
        history: Points kept per track; raised to the model's ``min_observations`` if lower.
            With no model, the fallback sees at most this many points.
    """

    max_gap_s: float = 0.25
    history: int = 8

    def __post_init__(self) -> None:
        require(isinstance(self.max_gap_s, int | float) and math.isfinite(self.max_gap_s)
                and self.max_gap_s > 0, 'max_gap_s', self.max_gap_s,
                'a finite number of seconds > 0')
        require(isinstance(self.history, int) and not isinstance(self.history, bool)
                and self.history >= 1, 'history', self.history, 'an integer >= 1')


@dataclass(frozen=True)
class Observation:
    """One observation of one target.

    Attributes:
        key: Which target (the input topic name).
        stamp_ns: Camera frame time, integer nanoseconds.
        uv_px: ``[2]`` pixel position; NaN when the target was not seen.
        frame_id: The camera optical frame the pixels are in.
    """

    key: str
    stamp_ns: int
    uv_px: np.ndarray
    frame_id: str = ''


@dataclass(frozen=True)
class TrackPrediction:
    """The prediction made for one observation.

    Attributes:
        observation: The observation predicted from (its stamp and frame stamp the output).
        track_id: Identifier of the track, unique within a :class:`Tracker`.
        length: Points the prediction was conditioned on.
        source: ``name`` of the predictor that made it (the model or the fallback).
        prediction: ``B = 1`` prediction, steps 1..N frames after the observation.
    """

    observation: Observation
    track_id: int
    length: int
    source: str
    prediction: Prediction


@dataclass
class _Track:
    track_id: int
    points: deque[np.ndarray]  # each [2] px, oldest first
    last_stamp_ns: int


@dataclass
class TrackerStats:
    """Counters since construction (for logs and diagnostics).

    ``calls`` counts predict calls per predictor name; ``model_batch_sizes`` maps a model
    batch size to how many calls had it.
    """

    observations: int = 0
    predictions: int = 0
    tracks_started: int = 0
    tracks_ended: Counter[str] = field(default_factory=Counter)
    calls: Counter[str] = field(default_factory=Counter)
    model_batch_sizes: Counter[int] = field(default_factory=Counter)
    model_failures: int = 0


class Tracker:
    """Per-key track state plus batched prediction (see the module docstring).

    Args:
        config: Gap and history settings.
        model: The main predictor, or None to use only the fallback.
        fallback: Predictor for short tracks and for model failures; must accept
            ``min_observations <= 1`` so that every valid observation gets a prediction.
    """

    def __init__(self, config: TrackerConfig, model: Predictor | None,
                 fallback: Predictor) -> None:
        self._image_frames: dict[str | None, tuple[tuple[float, float], float]] = {}
        self._warned_frames: set[str] = set()
        if fallback.min_observations > 1:
            msg = (f'fallback predictor {fallback.name} needs {fallback.min_observations} '
                   'points; it must accept a single point')
            raise ValueError(msg)
        self.model = model
        self.fallback = fallback
        self.stats = TrackerStats()
        self._tracks: dict[str, _Track] = {}
        self._next_id = 0
        self.config = config
        self._history = self._effective_history(config)

    def _effective_history(self, config: TrackerConfig) -> int:
        needed = self.model.min_observations if self.model is not None else 1
        return max(config.history, needed)

    @property
    def history(self) -> int:
        """Points kept per track."""
        return self._history

    def reconfigure(self, config: TrackerConfig) -> None:
        """Use ``config`` from now on; live tracks keep their (possibly trimmed) points."""
        self.config = config
        self._history = self._effective_history(config)
        for track in self._tracks.values():
            track.points = deque(track.points, maxlen=self._history)

    def set_image_frame(self, frame_id: str | None, centre_px: Sequence[float],
                        width_px: float) -> None:
        """Register the image centre and width of camera ``frame_id`` (None: the default for
        every ``frame_id`` without its own).

        Raises:
            UavPredictError: If the centre is not two finite numbers or the width is not
                positive.
        """
        frames = ImageFrames(np.asarray(centre_px, float).reshape(1, 2),
                             np.array([width_px], float))
        self._image_frames[frame_id] = ((float(frames.centre_px[0, 0]),
                                         float(frames.centre_px[0, 1])),
                                        float(frames.width_px[0]))

    def image_frame(self, frame_id: str) -> tuple[tuple[float, float], float] | None:
        """``((cx, cy), width)`` px used for tracks in camera ``frame_id``, or None."""
        return self._image_frames.get(frame_id, self._image_frames.get(None))

    def live_tracks(self) -> dict[str, int]:
        """``{key: number of points}`` of every live track."""
        return {key: len(track.points) for key, track in self._tracks.items()}

    def reset(self) -> None:
        """End every track."""
        for key in list(self._tracks):
            self._end(key, 'reset')

    def _end(self, key: str, reason: str) -> None:
        track = self._tracks.pop(key, None)
        if track is not None:
            self.stats.tracks_ended[reason] += 1
            LOG.debug('track %d of %s ended (%s) after %d points', track.track_id, key,
                      reason, len(track.points))

    def _start(self, key: str, stamp_ns: int) -> _Track:
        track = _Track(self._next_id, deque(maxlen=self._history), stamp_ns)
        self._next_id += 1
        self._tracks[key] = track
        self.stats.tracks_started += 1
        return track

    def observe(self, observation: Observation) -> tuple[int, np.ndarray] | None:
        """Apply one observation to its track.

        Returns:
            ``(track_id, window [L, 2] px)`` to predict from, or None when the observation
            was not usable (non-finite, malformed).
        """
        self.stats.observations += 1
        key = observation.key
        uv = np.asarray(observation.uv_px, dtype=float).reshape(-1)
        try:
            stamp_ns = int(observation.stamp_ns)
        except (TypeError, ValueError, OverflowError):
            self._end(key, 'bad stamp')
            return None
        if uv.shape != (2,) or not np.isfinite(uv).all():
            self._end(key, 'not seen')
            return None
        track = self._tracks.get(key)
        if track is not None:
            if stamp_ns <= track.last_stamp_ns:
                self._end(key, 'stamp went backwards')
                track = None
            elif stamp_ns - track.last_stamp_ns > self.config.max_gap_s * _NS_PER_S:
                self._end(key, 'gap')
                track = None
        if track is None:
            track = self._start(key, stamp_ns)
        track.points.append(uv)
        track.last_stamp_ns = stamp_ns
        return track.track_id, np.array(track.points)

    def step(self, observations: Sequence[Observation]) -> list[TrackPrediction]:
        """Apply ``observations`` in order and predict for each usable one.

        All model-ready windows are predicted in one ``model.predict`` call; shorter ones by
        the fallback, one call per length. A key may appear several times; each of its
        observations is predicted from the track as it was right after that observation.

        Returns:
            One entry per usable observation, in input order.
        """
        pending: list[tuple[Observation, int, np.ndarray]] = []
        for observation in observations:
            result = self.observe(observation)
            if result is not None:
                pending.append((observation, *result))
        if not pending:
            return []
        predictions: list[tuple[Prediction, str] | None] = [None] * len(pending)
        short: list[int] = []
        ready: list[int] = []
        needed = self.model.min_observations if self.model is not None else None
        for i, (_, _, window) in enumerate(pending):
            (ready if needed is not None and len(window) >= needed else short).append(i)
        frames = None
        if ready and uses_image_position(self.model):
            ready, frames = self._with_frames([pending[i][0] for i in ready], ready, short)
        if ready:
            assert self.model is not None and needed is not None
            batch = np.stack([pending[i][2][-needed:] for i in ready])  # [B, T, 2] px
            result = self._predict_model(batch, frames)
            if result is None:
                short.extend(ready)
            else:
                for b, i in enumerate(ready):
                    predictions[i] = (result.select(slice(b, b + 1)), self.model.name)
        by_length: dict[int, list[int]] = {}
        for i in short:
            by_length.setdefault(len(pending[i][2]), []).append(i)
        for indices in by_length.values():
            batch = np.stack([pending[i][2] for i in indices])  # [B, L, 2] px
            result = self.fallback.predict(batch)
            self.stats.calls[self.fallback.name] += 1
            for b, i in enumerate(indices):
                predictions[i] = (result.select(slice(b, b + 1)), self.fallback.name)
        out = []
        for (observation, track_id, window), made in zip(pending, predictions, strict=True):
            assert made is not None
            out.append(TrackPrediction(observation, track_id, len(window), made[1], made[0]))
        self.stats.predictions += len(out)
        return out

    def _with_frames(self, observations: list[Observation], ready: list[int],
                     short: list[int]) -> tuple[list[int], ImageFrames | None]:
        """The ready tracks whose camera has a known image frame, and their frames; the
        others are moved to ``short`` (the fallback)."""
        known, centres, widths = [], [], []
        for observation, i in zip(observations, ready, strict=True):
            frame = self.image_frame(observation.frame_id)
            if frame is None:
                short.append(i)
                if observation.frame_id not in self._warned_frames:
                    self._warned_frames.add(observation.frame_id)
                    LOG.warning('no image frame (size, centre) known for camera frame_id %r: '
                                'its tracks use %s until its CameraInfo arrives',
                                observation.frame_id, self.fallback.name)
                continue
            known.append(i)
            centres.append(frame[0])
            widths.append(frame[1])
        if not known:
            return [], None
        return known, ImageFrames(np.array(centres), np.array(widths))

    def _predict_model(self, batch: np.ndarray,
                       frames: ImageFrames | None = None) -> Prediction | None:
        assert self.model is not None
        try:
            result = (self.model.predict(batch) if frames is None
                      else self.model.predict(batch, frames))
        except Exception as exc:  # any model bug must degrade to the fallback, not crash
            self._model_failed(f'{type(exc).__name__}: {exc}')
            return None
        finite = (np.isfinite(result.mean_px).all() and np.isfinite(result.cov_px2).all()
                  and np.isfinite(result.weight).all())
        if result.batch != batch.shape[0] or not finite:
            self._model_failed(f'returned {result.batch} predictions for {batch.shape[0]} '
                               f'tracks, finite={finite}')
            return None
        self.stats.calls[self.model.name] += 1
        self.stats.model_batch_sizes[batch.shape[0]] += 1
        return result

    def _model_failed(self, reason: str) -> None:
        self.stats.model_failures += 1
        count = self.stats.model_failures
        if count <= 3 or count % 1000 == 0:  # a broken model fails every frame: keep logs short
            LOG.warning('model %s failed (%d times so far), using %s for this batch: %s',
                        self.model.name if self.model else '?', count, self.fallback.name,
                        reason)
