"""The self-scored model offline: :func:`self_scored_windows` replays tracks through
:class:`~uav_predict.self_scoring.online.SelfScoring` as the predictor node sees them, and
:class:`SelfScoredModel` is that predictor (the ``rnn_mdn`` row of ``uav-predict evaluate``).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from tqdm import tqdm

from uav_predict.data.misses import Misses
from uav_predict.data.stream import TrackStream, replay_track
from uav_predict.data.windows import Windows, track_and_frame
from uav_predict.errors import UavPredictError
from uav_predict.predictors.base import (
    ImageFrames,
    Prediction,
    Predictor,
    stack_predictions,
    uses_image_position,
)
from uav_predict.predictors.gaps import reads_gaps
from uav_predict.predictors.mixture_reduction import DEFAULT_ANSWER_COMPONENTS, reduce_mixture
from uav_predict.self_scoring.config import SelfScoringConfig
from uav_predict.self_scoring.online import SelfScoring, new_scoring
from uav_predict.track_types import TrackerConfig

#: The camera name offline tracks are scored under (the converter's bags use this frame_id,
#: so a live replay pools its evidence under the same name).
OFFLINE_CAMERA = 'camera_optical_frame'

#: Model forecasts computed together before they are scored (consecutive tracks, about this
#: many windows: a few thousand per model call, and a bound on the memory they hold).
CHUNK_FORECASTS = 4096


def self_scored_windows(tracks: Sequence[Any], windows: Windows, model: Predictor,
                        kalman: Predictor, *, config: SelfScoringConfig | None = None,
                        camera: str = OFFLINE_CAMERA,
                        scoring: SelfScoring | None = None,
                        misses: Misses | None = None,
                        tracker: TrackerConfig | None = None) -> Prediction:
    """The forecasts of :func:`self_scored_forecasts` (the same arguments)."""
    return self_scored_forecasts(tracks, windows, model, kalman, config=config, camera=camera,
                                 scoring=scoring, misses=misses, tracker=tracker).prediction


def self_scored_forecasts(tracks: Sequence[Any], windows: Windows, model: Predictor,
                          kalman: Predictor, *, config: SelfScoringConfig | None = None,
                          camera: str = OFFLINE_CAMERA,
                          scoring: SelfScoring | None = None,
                          misses: Misses | None = None,
                          tracker: TrackerConfig | None = None,
                          also_at: Sequence[tuple[str, int]] = (),
                          progress: bool = False) -> ScoredForecasts:
    """The forecasts the online predictor makes for ``windows``, self-scored, offline.

    Every frame of every track is replayed in order, as the predictor node sees it (one
    camera, tracks one after another; :func:`~uav_predict.data.stream.replay_track` says when
    a track coasts, ends and which forecasts the model makes). The experts' forecasts do not
    depend on the scoring state: those of consecutive tracks are computed first, in large
    batches (:data:`CHUNK_FORECASTS` model forecasts at a time), then :class:`SelfScoring`
    scores and combines them one frame at a time, in the same order as the node: the
    forecasts are a frame-by-frame replay's (test_batched_replay.py).

    Args:
        tracks: What ``windows`` were cut from, in the same order (annotated sequences,
            synthetic records or ``[F, 2]`` arrays, see
            :func:`uav_predict.data.windows.cut_windows`).
        windows: The windows to return forecasts for.
        model: The learned model.
        kalman: The filter (``min_observations`` 1), also the fallback of short tracks.
        config, camera: Self-scoring settings; the camera name of every track.
        scoring: The scoring state to run (default: a new one with ``config``), to read its
            :meth:`~uav_predict.self_scoring.online.SelfScoring.camera_scores` afterwards.
        misses: Detections hidden from the replay (never from the windows' truth).
        tracker: The tracker settings replayed (history, ``max_coast_frames``, and
            ``answer_components``: the forecasts are reduced as the tracker answers them).
        also_at: ``(sequence, frame)`` pairs whose forecasts are returned too
            (:attr:`ScoredForecasts.also`).
        progress: A progress bar over the replayed frames, on stderr (only on a terminal).

    Returns:
        ``[W]`` forecasts, one per window, made at its last observed frame, and which of
        them the model made.

    Raises:
        UavPredictError: If the tracker had no live track at a window's last frame.
    """
    scoring = scoring if scoring is not None else new_scoring(model, config)
    settings = tracker or TrackerConfig()
    out = _Collected(_window_ends(windows), {(str(n), int(t)): i for i, (n, t)
                                             in enumerate(also_at)}, len(windows))
    replays = [_replayed(item, position, misses, settings, model)
               for position, item in enumerate(tracks)]
    track_id = 0
    with tqdm(total=sum(r.stream.frame.size for r in replays), desc='self-scoring',
              unit='frame', leave=False, disable=True if not progress else None) as bar:
        for chunk in _chunks(replays, CHUNK_FORECASTS):
            for replay, experts in zip(chunk, _chunk_forecasts(chunk, model, kalman, scoring),
                                       strict=True):
                track_id = _score_track(scoring, camera, replay, experts, kalman, out,
                                        track_id)
                bar.update(replay.stream.frame.size)
    answer = settings.answer_components  # what the tracker answers: the reduced mixtures
    return ScoredForecasts(reduce_mixture(_stacked(out.found), answer), out.from_model,
                           reduce_mixture(_stacked(out.also), answer) if out.also else None)


@dataclass(frozen=True)
class _Replay:
    """One track as the tracker replays it (misses hidden) and the frames the model
    forecasts (``ready``: indices into ``stream.frame``)."""

    name: str
    track_px: np.ndarray
    frames: ImageFrames | None
    stream: TrackStream
    ready: np.ndarray


def _replayed(item: Any, position: int, misses: Misses | None, settings: TrackerConfig,
              model: Predictor) -> _Replay:
    """:func:`~uav_predict.data.stream.replay_track` of one of the tracks."""
    name, track_px, frames = track_and_frame(item, position)
    if misses is not None:
        track_px = misses.apply(name, track_px)
    T = model.min_observations
    stream = replay_track(track_px, model_frames=T, base=max(settings.history, T),
                          max_coast=settings.max_coast_frames,
                          model_reads_gaps=reads_gaps(model))
    return _Replay(name, track_px, frames, stream, np.flatnonzero(stream.ready))


def _chunks(replays: Sequence[_Replay], size: int) -> Iterator[list[_Replay]]:
    """Consecutive tracks, as few as make ``size`` model forecasts (the last chunk fewer)."""
    chunk: list[_Replay] = []
    count = 0
    for replay in replays:
        chunk.append(replay)
        count += replay.ready.size
        if count >= size:
            yield chunk
            chunk, count = [], 0
    if chunk:
        yield chunk


def _chunk_forecasts(chunk: Sequence[_Replay], model: Predictor, kalman: Predictor,
                     scoring: SelfScoring
                     ) -> list[_Experts | None]:
    """Every forecast of the tracks of ``chunk`` that does not depend on the scoring state
    (per track: the model's and the classical experts' of its ``ready`` windows, their
    contexts and the model's experts' points; None without any),
    in batches: one :func:`_expert_forecasts` per window width, on the windows of all the
    tracks of that width (a track's windows are as wide as its widest one)."""
    windows = [r.stream.windows(r.track_px, r.ready) if r.ready.size else None
               for r in chunk]
    groups: dict[tuple[int, bool], list[int]] = {}
    for i, (replay, batch) in enumerate(zip(chunk, windows, strict=True)):
        if batch is not None:
            groups.setdefault((batch.shape[1], replay.frames is None), []).append(i)
    made: list[_Experts | None] = [None] * len(chunk)
    for members in groups.values():
        sizes = [r.ready.size for r in (chunk[i] for i in members)]
        frames = _joined_frames([chunk[i].frames for i in members], sizes)
        joined = _expert_forecasts(np.concatenate([windows[i] for i in members]), frames,
                                   model, kalman, scoring, np.cumsum(sizes)[:-1])
        own, points = scoring.expert_points(joined[0])
        ends = np.cumsum([0, *sizes])
        for i, start, end in zip(members, ends[:-1], ends[1:], strict=True):
            part = slice(int(start), int(end))
            made[i] = _Experts(joined[0].select(part), joined[1].select(part),
                               joined[2][part], own[part], points[part])
    return made


class _Experts(NamedTuple):
    """A track's forecasts that do not depend on the scoring state, one per ``ready`` frame:
    the model's, the classical experts' and their windows' contexts, and each model
    component's weight within its expert and each expert's point
    (:meth:`~uav_predict.self_scoring.online.SelfScoring.expert_points`)."""

    model: Prediction
    classical: Prediction
    context: np.ndarray
    own: np.ndarray
    points: np.ndarray


def _joined_frames(frames: Sequence[ImageFrames | None], sizes: Sequence[int]
                   ) -> ImageFrames | None:
    """The image frames of the rows of tracks of ``sizes`` windows each (None: unknown)."""
    if any(f is None for f in frames):
        return None
    known = [f for f in frames if f is not None]
    return ImageFrames(np.concatenate([np.repeat(f.centre_px, n, axis=0)
                                       for f, n in zip(known, sizes, strict=True)]),
                       np.concatenate([np.repeat(f.width_px, n)
                                       for f, n in zip(known, sizes, strict=True)]))


class _Collected:
    """The forecasts of a replay wanted at windows' last frames (``wanted``) and elsewhere
    (``extra``), as they are made."""

    def __init__(self, wanted: dict[tuple[str, int], int], extra: dict[tuple[str, int], int],
                 windows: int) -> None:
        self.wanted, self.extra = wanted, extra
        self.found: list[Prediction | None] = [None] * windows
        self.also: list[Prediction | None] = [None] * len(extra)
        self.from_model = np.zeros(windows, dtype=bool)


def _score_track(scoring: SelfScoring, camera: str, replay: _Replay,
                 experts: _Experts | None,
                 kalman: Predictor, out: _Collected, last_id: int) -> int:
    """Replay one track's frames through ``scoring`` (the tracks the replay starts get ids
    after ``last_id``), keeping the wanted forecasts in ``out``; returns the last id used.
    The model's answers are made after the track's last frame
    (:meth:`~uav_predict.self_scoring.online.SelfScoring.combine_later`)."""
    name, track_px, stream = replay.name, replay.track_px, replay.stream
    slot = np.full(stream.frame.size, -1, dtype=np.int64)
    slot[np.flatnonzero(stream.ready)] = np.arange(int(stream.ready.sum()))
    track_id, segment = last_id, -1
    later: list[tuple[int | None, int | None]] = []  # where combine_later's answers go
    for m, t in enumerate(stream.frame.tolist()):
        if stream.segment[m] != segment:
            scoring.end_track(track_id)
            segment, track_id = int(stream.segment[m]), track_id + 1
        index = int(stream.index[m])
        scoring.observe([track_id], [camera], [index], track_px[t:t + 1])
        w, e = out.wanted.get((name, t)), out.extra.get((name, t))
        j = int(slot[m])
        if j >= 0:
            assert experts is not None
            one = slice(j, j + 1)
            made = (experts.model.select(one), experts.classical.select(one),
                    experts.context[one])
            points = (experts.own[one], experts.points[one])
            if w is None and e is None:  # no answer wanted here
                scoring.record([track_id], [camera], [index], *made, points=points)
            else:
                scoring.combine_later([track_id], [camera], [index], *made, points=points)
                later.append((w, e))
        elif w is not None or e is not None:
            combined = kalman.predict(stream.windows(track_px, np.array([m])))
            if w is not None:
                out.found[w] = combined
            if e is not None:
                out.also[e] = combined
    scoring.end_track(track_id)
    for (w, e), combined in zip(later, scoring.answers(), strict=True):
        if w is not None:
            out.found[w], out.from_model[w] = combined, True
        if e is not None:
            out.also[e] = combined
    return track_id


@dataclass(frozen=True)
class ScoredForecasts:
    """Forecasts of windows and which predictor made them.

    Attributes:
        prediction: ``W`` forecasts.
        from_model: ``[W]`` True where the learned model made the forecast (else its
            short-history fallback).
        also: The forecasts asked for with ``also_at``, in that order (None: none asked).
    """

    prediction: Prediction
    from_model: np.ndarray
    also: Prediction | None = None


def _window_ends(windows: Windows) -> dict[tuple[str, int], int]:
    """``{(sequence, last observed frame): window index}`` of every window."""
    return {(str(name), int(start) + windows.observed_px.shape[1] - 1): w
            for w, (name, start) in enumerate(zip(windows.sequence.tolist(),
                                                  windows.start_frame.tolist(), strict=True))}


def _expert_forecasts(batch: np.ndarray, frames: ImageFrames | None, model: Predictor,
                      kalman: Predictor, scoring: SelfScoring,
                      splits: np.ndarray | None = None
                      ) -> tuple[Prediction, Prediction, np.ndarray]:
    """The model's and the classical experts' forecasts of the windows ``batch [M, width,
    2]`` px (of several tracks: ``splits``, the rows where the next one starts; ``frames``:
    ``M`` rows), and the windows' contexts
    (:meth:`~uav_predict.self_scoring.classical.ClassicalPool.forecasts`).

    The model forecasts them in one batch (the default model's forecasts of a track's
    windows are bit for bit those it makes of them alone, checked on Anti-UAV410 val; only
    ``B = 1`` rounds differently, at float32); the classical experts each track's windows in
    one, as the replay always has (the filter's forecast is a matrix product whose rounding,
    1e-13 px, depends on the batch's size: batched across tracks, the last digits of the
    metrics would move).
    """
    made = (model.predict(batch, frames)
            if frames is not None and uses_image_position(model)
            else model.predict(batch))
    parts = np.split(batch, splits) if splits is not None and splits.size else [batch]
    classical = [scoring.classical.forecasts(part, kalman.predict(part)) for part in parts]
    if len(classical) == 1:
        return made, *classical[0]
    return (made, stack_predictions([c[0] for c in classical]),
            np.concatenate([c[1] for c in classical]))


def _stacked(found: list[Prediction | None]) -> Prediction:
    """The forecasts of every window as one batch; raises if any window has none."""
    missing = [w for w, p in enumerate(found) if p is None]
    if missing:
        msg = f'{len(missing)} window(s) have no self-scored forecast (not cut from tracks?)'
        raise UavPredictError(msg)
    return stack_predictions([p for p in found if p is not None])


@dataclass(frozen=True)
class SelfScoredModel:
    """A model and the filter under :class:`SelfScoring`: what the predictor node runs.

    It forecasts tracks, not isolated windows (a forecast depends on how the experts did on
    the earlier frames): :meth:`predict_windows` replays the tracks the windows were cut from.

    Attributes:
        model: The learned model.
        kalman: The filter.
        config: Self-scoring settings.
        name: The name its rows get in metrics tables.
        answer_components: Most Gaussians per forecast step, as the tracker answers
            (:attr:`~uav_predict.track_types.TrackerConfig.answer_components`; 0: the full
            mixture).
    """

    model: Predictor
    kalman: Predictor
    config: SelfScoringConfig = field(default_factory=SelfScoringConfig)
    name: str = 'rnn_mdn'
    answer_components: int = DEFAULT_ANSWER_COMPONENTS

    @property
    def min_observations(self) -> int:
        return self.model.min_observations

    @property
    def horizon(self) -> int:
        return self.model.horizon

    def new_scoring(self) -> SelfScoring:
        """A fresh scoring state for :meth:`predict_windows`."""
        return new_scoring(self.model, self.config)

    def predict_windows(self, tracks: Sequence[Any], windows: Windows,
                        scoring: SelfScoring | None = None,
                        misses: Misses | None = None,
                        also_at: Sequence[tuple[str, int]] = (),
                        progress: bool = False) -> ScoredForecasts:
        """See :func:`self_scored_forecasts`."""
        return self_scored_forecasts(tracks, windows, self.model, self.kalman,
                                     config=self.config, scoring=scoring, misses=misses,
                                     also_at=also_at, progress=progress,
                                     tracker=TrackerConfig(
                                         answer_components=self.answer_components))
