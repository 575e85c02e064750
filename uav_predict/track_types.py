"""The data of :mod:`uav_predict.tracker`: its settings, what goes in (observations, and
the checks that sort out the unusable ones), what comes out (per-observation predictions and
per-call batches) and its counters. ROS-free.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from uav_common.configuration import ranged, require, require_ranges
from uav_predict.data.annotations import MAX_COORDINATE_PX
from uav_predict.predictors.base import Prediction
from uav_predict.predictors.mixture_reduction import (
    DEFAULT_ANSWER_COMPONENTS,
    MAX_ANSWER_COMPONENTS,
)

#: Reasons in :attr:`TrackerStats.tracks_ended` that are evictions, not track ends.
EVICTION_REASONS = ('timeout', 'idle')
# Outcome of an observation's validation (before it meets its track), one code per
# observation in an int array. NOT_SEEN (NaN) coasts a live track; ENDED is an explicit end.
VALID, NOT_SEEN, INFINITE, BAD_STAMP, BAD_SHAPE, BEYOND, ENDED = range(7)
#: Why an observation of each invalid outcome ends its key's track.
END_REASON = {NOT_SEEN: 'not seen', INFINITE: 'not seen', BAD_STAMP: 'bad stamp',
              BAD_SHAPE: 'invalid observation', BEYOND: 'invalid observation',
              ENDED: 'ended'}


#: Upper bounds of :class:`TrackerConfig`: a time in seconds, points kept per track, live
#: tracks, and points of all tracks together (history x max_tracks).
MAX_SECONDS = 3600.0
MAX_HISTORY = 1000
MAX_TRACKS = 100_000
MAX_TRACK_POINTS = 10_000_000
MAX_COAST_FRAMES = 100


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
        track_timeout_s: A multi-target track whose last stamp is this far from its topic's
            newest frame is evicted, seconds; ``max_gap_s`` if that is longer (so that
            eviction never changes a prediction).
        max_tracks: Most tracks alive at once; a new one beyond is refused (counted, logged).
        max_coast_frames: A track that misses a detection (NaN, or its id absent from a
            frame) coasts: it gets a forecast for that frame, marked with the frames since
            its last detection, and keeps its history. After this many missed frames in a
            row the next miss ends it (0: every miss ends its track). Default: the horizon.
        answer_components: Most Gaussians per step of every forecast answered: a larger
            mixture (the model's ensemble and the filter, 13 for the shipped model) is
            reduced by Runnalls' moment-preserving merging, which keeps each step's mean
            and covariance (:mod:`uav_predict.predictors.mixture_reduction`); 0: the full
            mixture (the default: the reduction costs more CPU time than it saves).
            Self-scoring scores the full mixtures either way.

    Ranges (``ros2 param describe`` shows them): ``max_gap_s`` and ``track_timeout_s`` in
    (0, :data:`MAX_SECONDS`], ``history`` 1..:data:`MAX_HISTORY`, ``max_tracks``
    1..:data:`MAX_TRACKS`, ``max_coast_frames`` 0..:data:`MAX_COAST_FRAMES`,
    ``answer_components`` 0..:data:`MAX_ANSWER_COMPONENTS`, and
    ``(history + max_coast_frames) x max_tracks <= MAX_TRACK_POINTS`` (the track state's
    size: 160 MB of points at most).
    """

    max_gap_s: float = ranged(0.25, 0.0, MAX_SECONDS, low_open=True, unit='seconds')
    history: int = ranged(8, 1, MAX_HISTORY)
    self_scoring: bool = True
    track_timeout_s: float = ranged(1.0, 0.0, MAX_SECONDS, low_open=True, unit='seconds')
    max_tracks: int = ranged(1000, 1, MAX_TRACKS)
    max_coast_frames: int = ranged(12, 0, MAX_COAST_FRAMES)
    answer_components: int = ranged(DEFAULT_ANSWER_COMPONENTS, 0, MAX_ANSWER_COMPONENTS)

    def __post_init__(self) -> None:
        require_ranges(self)
        require(isinstance(self.self_scoring, bool), 'self_scoring', self.self_scoring,
                'true or false')
        # the track state is one [max_tracks, history + coast, 2] array at most: bound it
        frames = self.history + self.max_coast_frames
        require(frames * self.max_tracks <= MAX_TRACK_POINTS, 'history', self.history,
                f'at most {MAX_TRACK_POINTS // self.max_tracks - self.max_coast_frames} with '
                f'max_tracks={self.max_tracks} and max_coast_frames={self.max_coast_frames} '
                f'((history + max_coast_frames) x max_tracks <= {MAX_TRACK_POINTS})')


@dataclass(frozen=True)
class Observation:
    """One observation of one target.

    Attributes:
        key: Which target (the input topic name).
        stamp_ns: Camera frame time, integer nanoseconds.
        uv_px: ``[2]`` pixel position; NaN when the target was not seen (the track coasts).
        frame_id: The camera optical frame the pixels are in.
        ended: The target's track ends here (an explicit end; ``uv_px`` is not read).
    """

    key: str
    stamp_ns: int
    uv_px: np.ndarray
    frame_id: str = ''
    ended: bool = False


def observation_arrays(observations: Sequence[Observation]
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(stamps [B] int64 ns, uv [B, 2] px, status [B])`` of ``observations``: ``status``
    is ``BAD_STAMP`` for a stamp that is not an integer, ``ENDED`` for an explicit end,
    ``BAD_SHAPE`` for a position that is not two numbers (its ``uv`` NaN), else ``VALID`` (the
    positions are checked by :func:`classify_positions`)."""
    B = len(observations)
    stamps = np.zeros(B, dtype=np.int64)
    uv = np.full((B, 2), np.nan)
    status = np.zeros(B, dtype=np.int64)
    for b, observation in enumerate(observations):
        try:
            stamps[b] = int(observation.stamp_ns)
        except (TypeError, ValueError, OverflowError):
            status[b] = BAD_STAMP
            continue
        if observation.ended:
            status[b] = ENDED
            continue
        try:
            one = np.asarray(observation.uv_px, dtype=float).reshape(-1)
        except (TypeError, ValueError, OverflowError):
            one = np.empty(0)
        if one.shape != (2,):
            status[b] = BAD_SHAPE
        else:
            uv[b] = one
    return stamps, uv, status


def classify_positions(uv: np.ndarray, status: np.ndarray) -> np.ndarray:
    """``status`` completed with the checks of the ``[B, 2]`` px positions (vectorised):
    ``NOT_SEEN`` for NaN, ``INFINITE``, ``BEYOND`` for a coordinate beyond
    ``MAX_COORDINATE_PX``."""
    out = status.copy()
    fresh = out == VALID
    finite = np.isfinite(uv).all(axis=1)
    nan = np.isnan(uv).any(axis=1)
    out[fresh & ~finite & nan] = NOT_SEEN
    out[fresh & ~finite & ~nan] = INFINITE
    beyond = finite & (np.abs(np.where(finite[:, None], uv, 0.0)).max(axis=1)
                       > MAX_COORDINATE_PX)
    out[fresh & beyond] = BEYOND
    return out


@dataclass(frozen=True)
class TrackPrediction:
    """The prediction made for one observation.

    Attributes:
        observation: The observation predicted from (its stamp and frame stamp the output).
        track_id: Identifier of the track, unique within a :class:`Tracker`.
        length: Frames of the track the prediction was conditioned on (detected or missed).
        source: ``name`` of the predictor that made it (the model or the fallback).
        prediction: ``B = 1`` prediction, steps 1..N frames after the observation.
        coast: Frames since the track's last detection (0: the observation is one; the
            track coasts while it is positive).
        fallback: The short-history fallback made it (not the learned model).
    """

    observation: Observation
    track_id: int
    length: int
    source: str
    prediction: Prediction
    coast: int = 0
    fallback: bool = False


@dataclass(frozen=True)
class PredictionBatch:
    """Predictions for several observations of one step, made by one predictor call.

    Attributes:
        positions: ``[b]`` indices of the observations in the step's input (for
            :meth:`~uav_predict.tracker.Tracker.step_frame`, indices past its ``keys`` are
            tracks the frame missed, in the order of :attr:`labels`).
        track_ids: ``[b]`` their tracks.
        lengths: ``[b]`` frames each prediction was conditioned on.
        source: ``name`` of the predictor that made them.
        prediction: ``B = b`` predictions (all of one horizon and component count).
        coast: ``[b]`` frames since each track's last detection (0: detected now).
        labels: ``[b]`` the caller's label of each track (``step_frame``'s ``labels``; -1
            where none was given).
        fallback: The short-history fallback made them (not the learned model).
    """

    positions: np.ndarray
    track_ids: np.ndarray
    lengths: np.ndarray
    source: str
    prediction: Prediction
    coast: np.ndarray
    labels: np.ndarray
    fallback: bool = False

    def __len__(self) -> int:
        return int(self.positions.size)


@dataclass
class TrackerStats:
    """Counters since construction (for logs and diagnostics).

    ``calls`` counts predict calls per predictor name; ``model_batch_sizes`` maps a model
    batch size to how many calls had it. ``invalid_observations`` counts observations rejected
    as malformed (bad stamp, not two numbers, infinite, beyond ``MAX_COORDINATE_PX``; NaN, the
    "not seen" marker, is not counted); ``dropped_predictions`` counts usable observations
    whose prediction was dropped because the fallback could not make a finite one.
    ``tracks_ended`` counts by reason, evictions (``timeout``: stamp time, ``idle``: the caller
    freed a silent input) included; ``refused_tracks`` counts observations that would have
    started a track beyond ``max_tracks``. ``predictions_by_source`` counts predictions per
    predictor name; ``coasted`` counts the predictions made for missed frames.
    """

    observations: int = 0
    predictions: int = 0
    coasted: int = 0
    tracks_started: int = 0
    tracks_ended: Counter[str] = field(default_factory=Counter)
    refused_tracks: int = 0
    calls: Counter[str] = field(default_factory=Counter)
    predictions_by_source: Counter[str] = field(default_factory=Counter)
    model_batch_sizes: Counter[int] = field(default_factory=Counter)
    model_failures: int = 0
    invalid_observations: int = 0
    dropped_predictions: int = 0

    @property
    def tracks_evicted(self) -> int:
        """Tracks evicted (timeout or idle input)."""
        return sum(self.tracks_ended[r] for r in EVICTION_REASONS)
