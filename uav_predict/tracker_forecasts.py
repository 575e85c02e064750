"""The forecasting half of :class:`uav_predict.tracker.Tracker`: which predictor forecasts
which track of a step, the windows they read, and the forecasts kept for coasting tracks.

:class:`TrackerForecasts` is the tracker's base class (the track state is in
:mod:`uav_predict.tracker`); its methods read the attributes declared here. ROS-free.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from uav_predict.camera_frames import CameraFrames
from uav_predict.predictor_calls import PredictorCalls
from uav_predict.predictors.base import Prediction, Predictor, uses_image_position
from uav_predict.predictors.gaps import reads_gaps
from uav_predict.predictors.mixture_reduction import reduce_mixture
from uav_predict.self_scoring.online import SelfScoring
from uav_predict.track_types import PredictionBatch, TrackerConfig, TrackerStats


@dataclass(frozen=True)
class StepTracks:
    """Per usable observation of one step: its position in the input, track, frames held,
    index of the frame in its track, frames since the last detection and label."""

    position: np.ndarray
    track_id: np.ndarray
    length: np.ndarray
    index: np.ndarray
    coast: np.ndarray
    labels: np.ndarray

    def batch(self, which: np.ndarray, source: str, prediction: Prediction, base: int,
              fallback: bool = False) -> PredictionBatch:
        """The batch of the tracks ``which`` (``base``: frames read while detected)."""
        read = np.minimum(self.length[which], base + self.coast[which])
        return PredictionBatch(self.position[which], self.track_id[which], read, source,
                               prediction, self.coast[which], self.labels[which], fallback)


def key_rounds(keys: list[str]) -> np.ndarray:
    """``[B]`` the round of each observation: the r-th observation of a key goes into round
    r (almost always there is one round), so each round updates distinct tracks with array
    operations."""
    round_of = np.zeros(len(keys), dtype=np.int64)
    if len(set(keys)) != len(keys):
        seen: dict[str, int] = {}
        for b, key in enumerate(keys):
            r = seen.get(key, 0)
            seen[key] = r + 1
            round_of[b] = r
    return round_of


def compact_answer(batch: PredictionBatch, components: int) -> PredictionBatch:
    """``batch`` with each forecast step reduced to at most ``components`` Gaussians
    (:func:`~uav_predict.predictors.mixture_reduction.reduce_mixture`; 0: as it is): what the
    tracker answers, after self-scoring has combined and recorded the forecasts."""
    reduced = reduce_mixture(batch.prediction, components)
    return batch if reduced is batch.prediction else replace(batch, prediction=reduced)


def track_windows(track: StepTracks, points: np.ndarray, which: np.ndarray, base: int
              ) -> np.ndarray:
    """The windows of the tracks ``which``: the last ``base`` frames up to each one's
    last detection and the frames it coasted since (no more than the track has), NaN
    before that, as one ``[b, width, 2]`` array."""
    coast = track.coast[which]
    frames = np.minimum(track.length[which], base + coast)
    width = int(frames.max())
    window = points[which, -width:]
    if int(frames.min()) < width:
        window = window.copy()
        window[np.arange(width)[None, :] < (width - frames)[:, None]] = np.nan
    return window


class TrackerForecasts:
    """The forecasts of one tracker step (see the module docstring)."""

    model: Predictor | None
    fallback: Predictor
    config: TrackerConfig
    stats: TrackerStats
    _calls: PredictorCalls
    _scoring: SelfScoring | None
    _image_frames: CameraFrames
    _base: int
    #: Per track id: the model's own forecast at its last detection (mean, cov, weight of
    #: one track), what a coasting track's forecast is made from (one model call a frame)
    _at_detection: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]

    def _predict(self, track: StepTracks, points: np.ndarray, frame_ids: list[str],
                 rounds: list[np.ndarray]) -> list[PredictionBatch]:
        """Predict the ``P`` usable observations: ``points [P, H, 2]`` px hold each track's
        frames in its last ``length`` rows (NaN: missed)."""
        P = track.position.size
        needed = self.model.min_observations if self.model is not None else None
        if needed is None:
            is_ready = np.zeros(P, dtype=bool)
        else:
            is_ready = track.length >= needed
            if not reads_gaps(self.model):
                is_ready &= np.isfinite(points[:, -needed:, 0]).all(axis=1)
            elif self.config.max_coast_frames > 0:  # two detections to read a motion from
                window = points[:, -(needed + int(track.coast.max())):, 0]
                age = np.arange(window.shape[1])[::-1][None, :]
                inside = (age < needed + track.coast[:, None]) & (age < track.length[:, None])
                is_ready &= (np.isfinite(window) & inside).sum(axis=1) >= 2
        ready = np.flatnonzero(is_ready)
        short = list(np.flatnonzero(~is_ready).tolist())
        frames = None
        if ready.size and uses_image_position(self.model):
            ready, frames = self._image_frames.split(frame_ids, ready, short,
                                                    self.fallback.name)
        out: list[PredictionBatch] = []
        scored = False
        if ready.size:
            assert self.model is not None and needed is not None
            batch = track_windows(track, points, ready, needed)  # [B, T (+ coast), 2] px
            last, known = self._last_forecasts(track, ready)
            result = self._calls.model_batch(batch, frames, last, known)
            if result is not None:
                self._keep_at_detection(track, ready, result)
            if result is None:
                short.extend(ready.tolist())
            elif self._scoring is not None:
                out.extend(self._self_score(track, points, frame_ids, rounds, ready, result,
                                            batch))
                scored = True
            else:
                out.append(track.batch(ready, self.model.name, result, self._base))
        if self._scoring is not None and not scored:  # the truth still matures forecasts
            self._scoring.observe_rounds(rounds, track.track_id.tolist(), frame_ids,
                                         track.index, points[:, -1])
        if short:
            short_rows = np.array(sorted(short), dtype=np.int64)
            for i in short_rows[track.coast[short_rows] == 0].tolist():
                # detected but not forecast by the model: no forecast of this detection to
                # coast from (an older one must not be used)
                self._at_detection.pop(int(track.track_id[i]), None)
            out.extend(self._fallback(track, points, short_rows))
        out = [compact_answer(made, self.config.answer_components) for made in out]
        for made_batch in out:
            self.stats.predictions_by_source[made_batch.source] += len(made_batch)
            self.stats.predictions += len(made_batch)
            self.stats.coasted += int(np.count_nonzero(made_batch.coast))
        return out

    def _last_forecasts(self, track: StepTracks, ready: np.ndarray
                        ) -> tuple[Prediction | None, np.ndarray | None]:
        """The model's forecasts at the last detection of the coasting tracks among ``ready``
        (a ``B``-row Prediction, and which rows hold one), or ``(None, None)``."""
        held: list[tuple[int, tuple[np.ndarray, np.ndarray, np.ndarray]]] = []
        for j in np.flatnonzero(track.coast[ready] > 0).tolist():
            made = self._at_detection.get(int(track.track_id[ready[j]]))
            if made is not None:
                held.append((j, made))
        if not held:
            return None, None
        mean, cov, weight = held[0][1]
        B = ready.size
        out = Prediction(np.zeros((B, *mean.shape)),
                         np.broadcast_to(np.eye(2), (B, *cov.shape)).copy(),
                         np.full((B, *weight.shape), 1.0 / weight.shape[-1]))
        known = np.zeros(B, dtype=bool)
        for j, (m, c, w) in held:
            if m.shape == mean.shape:  # (one model: always)
                out.mean_px[j], out.cov_px2[j], out.weight[j] = m, c, w
                known[j] = True
        return out, known

    def _keep_at_detection(self, track: StepTracks, ready: np.ndarray, result: Prediction) -> None:
        """Keep the model's forecasts of the tracks among ``ready`` detected this frame (one
        copy of those rows; each track keeps views into it)."""
        detected = np.flatnonzero(track.coast[ready] == 0)
        kept = result.select(detected)  # (fancy indexing: a copy)
        for k, j in enumerate(detected.tolist()):
            self._at_detection[int(track.track_id[ready[j]])] = (
                kept.mean_px[k], kept.cov_px2[k], kept.weight[k])

    def _fallback(self, track: StepTracks, points: np.ndarray, short: np.ndarray
                  ) -> list[PredictionBatch]:
        """The fallback's forecasts of the tracks ``short``, one call per window width."""
        out = []
        frames = np.minimum(track.length[short], self._base + track.coast[short])
        for L in np.unique(frames).tolist():
            members = short[frames == L]
            made, keep = self._calls.fallback_batch(points[members, -L:])
            if made is not None:
                out.append(track.batch(members[keep], self.fallback.name, made, self._base,
                                       fallback=True))
        return out

    def _self_score(self, track: StepTracks, points: np.ndarray, frame_ids: list[str],
                    rounds: list[np.ndarray], ready: np.ndarray, result: Prediction,
                    batch: np.ndarray) -> list[PredictionBatch]:
        """The self-scored combination (:meth:`SelfScoring.score_rounds`) of the model's
        forecasts ``result`` of the ``ready`` observations and the fallback's on the same
        ``batch`` windows."""
        assert self._scoring is not None and self.model is not None
        second, context = self._calls.second_opinion(batch), None
        if second is not None:
            second, context = self._scoring.classical.forecasts(batch, second)
        scored = self._scoring.score_rounds(rounds, track.track_id.tolist(), frame_ids,
                                            track.index, points[:, -1], ready, result,
                                            second, context)
        return [track.batch(which, self.model.name, made, self._base)
                for which, made in scored]
