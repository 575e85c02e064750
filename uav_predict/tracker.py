"""Online multi-track prediction core: per-track state and one batched model call per step.

The predictor node (``uav_predict.ros.predictor_node``) is a thin shell around
:class:`Tracker`; this module imports no ROS and is tested without middleware.

Track contract (docs/ROS_INTERFACE.md): every input key (topic) carries one target at a time,
one observation per camera frame, stamped with the frame time. An observation ends the current
track of its key and

* starts nothing, if it is NaN or otherwise non-finite (target not seen);
* starts nothing, if it is malformed: a stamp that is not an integer, a position that is not
  two numbers or lies beyond :data:`~uav_predict.annotations.MAX_COORDINATE_PX` (1e5 px, far
  outside any image: a corrupt value); these, and infinite positions, are counted in
  :attr:`TrackerStats.invalid_observations`;
* starts a new track with itself, if its stamp is not later than the previous one (time went
  backwards or repeated, e.g. a bag restarted) or later by more than ``max_gap_s``.

Each track keeps only the last ``history`` points. :meth:`Tracker.step` predicts for every
valid observation: all tracks with at least ``model.min_observations`` points go into *one*
``model.predict`` call (their last ``model.min_observations`` points, so the batch is
rectangular); shorter tracks go to the fallback predictor (the constant-velocity Kalman
filter), one call per distinct length. A model that raises or returns non-finite values is
replaced by the fallback for that batch, and the reason is logged. Nothing non-finite is ever
returned: a fallback forecast that is not finite (or a fallback that raises) drops that
observation's prediction, counted in :attr:`TrackerStats.dropped_predictions` and logged.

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

from uav_predict.annotations import MAX_COORDINATE_PX
from uav_predict.predictors.base import ImageFrames, Prediction, Predictor, uses_image_position
from uav_predict.self_scoring import SelfScoring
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
        self_scoring: Weight each model forecast against the fallback's by how both have
            done on the track and its camera so far, and recalibrate the covariances
            (:mod:`uav_predict.self_scoring`); False: the model's forecasts as they are.
    """

    max_gap_s: float = 0.25
    history: int = 8
    self_scoring: bool = True

    def __post_init__(self) -> None:
        require(isinstance(self.max_gap_s, int | float) and math.isfinite(self.max_gap_s)
                and self.max_gap_s > 0, 'max_gap_s', self.max_gap_s,
                'a finite number of seconds > 0')
        require(isinstance(self.self_scoring, bool), 'self_scoring', self.self_scoring,
                'true or false')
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
    count: int = 0  # points the track has had (the index of the next one)


@dataclass
class TrackerStats:
    """Counters since construction (for logs and diagnostics).

    ``calls`` counts predict calls per predictor name; ``model_batch_sizes`` maps a model
    batch size to how many calls had it. ``invalid_observations`` counts observations rejected
    as malformed (bad stamp, not two numbers, infinite, beyond ``MAX_COORDINATE_PX``; NaN, the
    "not seen" marker, is not counted); ``dropped_predictions`` counts usable observations
    whose prediction was dropped because the fallback could not make a finite one.
    """

    observations: int = 0
    predictions: int = 0
    tracks_started: int = 0
    tracks_ended: Counter[str] = field(default_factory=Counter)
    calls: Counter[str] = field(default_factory=Counter)
    model_batch_sizes: Counter[int] = field(default_factory=Counter)
    model_failures: int = 0
    invalid_observations: int = 0
    dropped_predictions: int = 0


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
        self._scoring: SelfScoring | None = None
        self._configure_scoring(config)

    def _configure_scoring(self, config: TrackerConfig) -> None:
        if not (config.self_scoring and self.model is not None):
            self._scoring = None
        elif self._scoring is None:
            self._scoring = SelfScoring(self.model.horizon)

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
        self._configure_scoring(config)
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
            if self._scoring is not None:
                self._scoring.end_track(track.track_id)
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
            was not usable (non-finite, malformed, beyond ``MAX_COORDINATE_PX``); every
            position in a returned window is finite and within that bound.
        """
        self.stats.observations += 1
        key = observation.key
        try:
            stamp_ns = int(observation.stamp_ns)
        except (TypeError, ValueError, OverflowError):
            self.stats.invalid_observations += 1
            self._end(key, 'bad stamp')
            return None
        try:
            uv = np.asarray(observation.uv_px, dtype=float).reshape(-1)
        except (TypeError, ValueError, OverflowError):
            uv = np.empty(0)
        if uv.shape != (2,):
            self.stats.invalid_observations += 1
            self._end(key, 'invalid observation')
            return None
        if not np.isfinite(uv).all():
            self.stats.invalid_observations += int(not np.isnan(uv).any())
            self._end(key, 'not seen')
            return None
        if np.abs(uv).max() > MAX_COORDINATE_PX:
            self.stats.invalid_observations += 1
            self._end(key, 'invalid observation')
            self._log_rejected(key, uv)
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
        track.count += 1
        track.last_stamp_ns = stamp_ns
        return track.track_id, np.array(track.points)

    def step(self, observations: Sequence[Observation]) -> list[TrackPrediction]:
        """Apply ``observations`` in order and predict for each usable one.

        All model-ready windows are predicted in one ``model.predict`` call; shorter ones by
        the fallback, one call per length. A key may appear several times; each of its
        observations is predicted from the track as it was right after that observation.

        Returns:
            One entry per usable observation, in input order, except those whose prediction
            was dropped (see :attr:`TrackerStats.dropped_predictions`); every returned
            prediction is finite.
        """
        pending: list[tuple[Observation, int, np.ndarray]] = []
        indices: list[int] = []  # each pending observation's index in its track
        for observation in observations:
            result = self.observe(observation)
            if result is not None:
                pending.append((observation, *result))
                indices.append(self._tracks[observation.key].count - 1)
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
            elif self._scoring is not None:
                self._self_score(pending, indices, ready, result, predictions, batch)
            else:
                for b, i in enumerate(ready):
                    predictions[i] = (result.select(slice(b, b + 1)), self.model.name)
        by_length: dict[int, list[int]] = {}
        for i in short:
            by_length.setdefault(len(pending[i][2]), []).append(i)
        for indices in by_length.values():
            batch = np.stack([pending[i][2] for i in indices])  # [B, L, 2] px
            for b, made in enumerate(self._predict_fallback(batch)):
                if made is not None:
                    predictions[indices[b]] = (made, self.fallback.name)
        out = []
        for (observation, track_id, window), made in zip(pending, predictions, strict=True):
            if made is None:
                continue  # dropped: no finite prediction (counted and logged)
            out.append(TrackPrediction(observation, track_id, len(window), made[1], made[0]))
        self.stats.predictions += len(out)
        return out

    def _self_score(self, pending: list[tuple[Observation, int, np.ndarray]],
                    indices: list[int], ready: list[int], result: Prediction,
                    predictions: list[tuple[Prediction, str] | None],
                    batch: np.ndarray) -> None:
        """Fill ``predictions`` of the ``ready`` tracks with the self-scored combination of
        the model's forecasts ``result`` and the fallback's on the same ``batch`` windows;
        tracks with no finite fallback forecast keep the raw model's.

        The points of the batch are scored in rounds (the first observation of every track,
        then the second, ...), each round's forecasts made after its points are scored, so a
        track with several observations in one batch is handled as if they came one by one.
        """
        assert self._scoring is not None and self.model is not None
        scoring = self._scoring
        filtered = self._fallback_batch(batch)  # [B] (or None)
        usable = (np.zeros(len(ready), dtype=bool) if filtered is None
                  else _finite_rows(filtered))  # tracks with a finite filter forecast
        slot = {i: b for b, i in enumerate(ready)}
        seen: dict[int, int] = {}
        rounds: list[list[int]] = []
        for i, (_, track_id, _) in enumerate(pending):
            r = seen.get(track_id, 0)
            seen[track_id] = r + 1
            if r == len(rounds):
                rounds.append([])
            rounds[r].append(i)
        for members in rounds:
            scoring.observe([pending[i][1] for i in members],
                            [pending[i][0].frame_id for i in members],
                            [indices[i] for i in members],
                            np.array([pending[i][2][-1] for i in members]))
            both = [i for i in members if i in slot and usable[slot[i]]]
            if both:
                rows = np.array([slot[i] for i in both])
                model, kalman = result.select(rows), filtered.select(rows)
                combined = scoring.combine([pending[i][1] for i in both],
                                           [pending[i][0].frame_id for i in both],
                                           [indices[i] for i in both], model, kalman)
                for b, i in enumerate(both):
                    predictions[i] = (combined.select(slice(b, b + 1)), self.model.name)
            for i in members:
                if i in slot and not usable[slot[i]]:
                    b = slot[i]
                    predictions[i] = (result.select(slice(b, b + 1)), self.model.name)

    def _fallback_batch(self, batch: np.ndarray) -> Prediction | None:
        """The fallback's forecasts of the ``[B, T, 2]`` windows in one call, or None if it
        raised (the model's forecasts are then used as they are)."""
        try:
            result = self.fallback.predict(batch)
        except Exception as exc:  # the model's forecasts stand without a second opinion
            LOG.debug('fallback %s failed for self-scoring: %s', self.fallback.name, exc)
            return None
        self.stats.calls[self.fallback.name] += 1
        return result if result.batch == batch.shape[0] else None

    def _predict_fallback(self, batch: np.ndarray) -> list[Prediction | None]:
        """``B = 1`` fallback predictions of the ``[B, L, 2]`` windows, None for each track
        whose prediction is not finite (or for which the fallback raised)."""
        try:
            result = self.fallback.predict(batch)
            self.stats.calls[self.fallback.name] += 1
            if result.batch != batch.shape[0]:
                msg = f'returned {result.batch} predictions for {batch.shape[0]} tracks'
                raise ValueError(msg)
        except Exception as exc:  # one bad window must not cost the others their prediction
            if batch.shape[0] > 1:
                return [made for b in range(batch.shape[0])
                        for made in self._predict_fallback(batch[b:b + 1])]
            self._drop(f'{type(exc).__name__}: {exc}')
            return [None]
        out: list[Prediction | None] = []
        for b in range(batch.shape[0]):
            one = result.select(slice(b, b + 1))
            if _finite(one):
                out.append(one)
            else:
                self._drop(f'non-finite forecast from {batch[b, -1].tolist()} px')
                out.append(None)
        return out

    def _drop(self, reason: str) -> None:
        self.stats.dropped_predictions += 1
        count = self.stats.dropped_predictions
        if count <= 3 or count % 1000 == 0:
            LOG.warning('fallback %s made no usable prediction (%d dropped so far): %s',
                        self.fallback.name, count, reason)

    def _log_rejected(self, key: str, uv: np.ndarray) -> None:
        count = self.stats.invalid_observations
        if count <= 3 or count % 1000 == 0:
            LOG.warning('observation on %s at %s px is beyond %g px, not an image position '
                        '(%d invalid observations so far); its track ends', key, uv.tolist(),
                        MAX_COORDINATE_PX, count)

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
        finite = _finite(result)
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


def _finite_rows(prediction: Prediction) -> np.ndarray:
    """``[B]`` bool: True for each track whose forecast is finite throughout."""
    B = prediction.batch
    return (np.isfinite(prediction.mean_px.reshape(B, -1)).all(axis=1)
            & np.isfinite(prediction.cov_px2.reshape(B, -1)).all(axis=1)
            & np.isfinite(prediction.weight.reshape(B, -1)).all(axis=1))


def _finite(prediction: Prediction) -> bool:
    """True if every mean, covariance and weight of ``prediction`` is finite."""
    return bool(np.isfinite(prediction.mean_px).all() and np.isfinite(prediction.cov_px2).all()
                and np.isfinite(prediction.weight).all())
