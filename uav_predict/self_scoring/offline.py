"""The self-scored model offline: :func:`self_scored_windows` replays tracks through
:class:`~uav_predict.self_scoring.online.SelfScoring` as the predictor node sees them, and
:class:`SelfScoredModel` is that predictor (the ``rnn_mdn`` row of ``uav-predict evaluate``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from uav_predict.data.windows import Windows, track_and_frame
from uav_predict.errors import UavPredictError
from uav_predict.predictors.base import ImageFrames, Prediction, Predictor, uses_image_position
from uav_predict.self_scoring.config import SelfScoringConfig
from uav_predict.self_scoring.online import SelfScoring, new_scoring

#: The camera name offline tracks are scored under (the converter's bags use this frame_id,
#: so a live replay pools its evidence under the same name).
OFFLINE_CAMERA = 'camera_optical_frame'


def self_scored_windows(tracks: Sequence[Any], windows: Windows, model: Predictor,
                        kalman: Predictor, *, config: SelfScoringConfig | None = None,
                        camera: str = OFFLINE_CAMERA,
                        scoring: SelfScoring | None = None) -> Prediction:
    """The forecasts the online predictor makes for ``windows``, self-scored, offline.

    Every frame of every track is replayed in order, as the predictor node sees it (one
    camera, tracks one after another; a track ends at an absent frame): each frame with
    ``model.min_observations`` points of history gets both experts' forecasts from its last
    ``min_observations`` points (computed in one batch per track: they do not depend on the
    scoring state), then :class:`SelfScoring` scores and combines them in frame order.

    Args:
        tracks: What ``windows`` were cut from, in the same order (annotated sequences,
            synthetic records or ``[F, 2]`` arrays, see
            :func:`uav_predict.data.windows.cut_windows`).
        windows: The windows to return forecasts for.
        model: The learned model.
        kalman: The filter (``min_observations`` 1).
        config: Self-scoring settings.
        camera: Camera name of every track.
        scoring: The scoring state to run (default: a new one with ``config``), to read its
            :meth:`~uav_predict.self_scoring.online.SelfScoring.camera_scores` afterwards.

    Returns:
        ``[W]`` forecasts, one per window, made at its last observed frame.
    """
    scoring = scoring if scoring is not None else new_scoring(model, config)
    T = model.min_observations
    wanted = _window_ends(windows)
    found: list[Prediction | None] = [None] * len(windows)
    next_track = 0
    for position, item in enumerate(tracks):
        name, track_px, frames = track_and_frame(item, position)
        present = np.isfinite(track_px).all(axis=1)
        run_start = _run_starts(present)
        ends = np.flatnonzero(present & (np.arange(len(track_px)) - run_start >= T - 1))
        if ends.size:
            made, filtered = _expert_forecasts(track_px, ends, frames, model, kalman)
        forecast_at = {int(t): m for m, t in enumerate(ends)}
        track_id = -1
        for t in range(len(track_px)):
            if not present[t]:
                continue
            if run_start[t] == t:
                next_track += 1
                track_id = next_track
            index = t - int(run_start[t])
            scoring.observe([track_id], [camera], [index], track_px[t:t + 1])
            m = forecast_at.get(t)
            if m is None:
                continue
            one = slice(m, m + 1)
            combined = scoring.combine([track_id], [camera], [index], made.select(one),
                                       filtered.select(one))
            w = wanted.get((name, t))
            if w is not None:
                found[w] = combined
        scoring.end_track(track_id)
    return _stacked(found)


def _window_ends(windows: Windows) -> dict[tuple[str, int], int]:
    """``{(sequence, last observed frame): window index}`` of every window."""
    return {(str(name), int(start) + windows.observed_px.shape[1] - 1): w
            for w, (name, start) in enumerate(zip(windows.sequence.tolist(),
                                                  windows.start_frame.tolist(), strict=True))}


def _run_starts(present: np.ndarray) -> np.ndarray:
    """``[F]`` the first frame of the run of present frames each frame is in."""
    run_start = np.zeros(len(present), dtype=np.int64)
    for t in range(1, len(present)):
        run_start[t] = run_start[t - 1] if present[t - 1] else t
    return run_start


def _expert_forecasts(track_px: np.ndarray, ends: np.ndarray, frames: ImageFrames | None,
                      model: Predictor, kalman: Predictor) -> tuple[Prediction, Prediction]:
    """The model's and the filter's forecasts made at frames ``ends`` of ``track_px``, each
    from its last ``model.min_observations`` points (one batch each)."""
    T = model.min_observations
    batch = track_px[ends[:, None] + np.arange(-T + 1, 1)]  # [M, T, 2] px
    made = (model.predict(batch, frames.select(np.zeros(ends.size, np.int64)))
            if frames is not None and uses_image_position(model)
            else model.predict(batch))
    return made, kalman.predict(batch)


def _stacked(found: list[Prediction | None]) -> Prediction:
    """The forecasts of every window as one batch; raises if any window has none."""
    missing = [w for w, p in enumerate(found) if p is None]
    if missing:
        msg = f'{len(missing)} window(s) have no self-scored forecast (not cut from tracks?)'
        raise UavPredictError(msg)
    return Prediction(np.concatenate([p.mean_px for p in found if p is not None]),
                      np.concatenate([p.cov_px2 for p in found if p is not None]),
                      np.concatenate([p.weight for p in found if p is not None]))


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
    """

    model: Predictor
    kalman: Predictor
    config: SelfScoringConfig = field(default_factory=SelfScoringConfig)
    name: str = 'rnn_mdn'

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
                        scoring: SelfScoring | None = None) -> Prediction:
        """See :func:`self_scored_windows`."""
        return self_scored_windows(tracks, windows, self.model, self.kalman,
                                   config=self.config, scoring=scoring)
