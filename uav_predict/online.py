"""The Python entry point for a tracker written in Python: feed one camera frame of detections,
get every track's forecast. No ROS import.

:class:`OnlinePredictor` wraps :class:`uav_predict.tracker.Tracker` exactly as the predictor
node does (the same model loading, Kalman fallback for short tracks, self-scoring per
camera), so its forecasts equal the node's for the same frames. Each camera is one group of
tracks. A track whose id is absent from a frame coasts: it gets a forecast for that frame
(``Forecast.coast`` frames since its last detection) and keeps its history, for up to
``max_coast_frames`` frames in a row; ``(nan, nan)`` ends it at once, and so do a stamp that
goes backwards and a gap longer than ``max_gap_s``. Example: the README's "Python" section.
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uav_predict.errors import UavPredictError
from uav_predict.predictors.base import Predictor
from uav_predict.predictors.registry import load_online_models
from uav_predict.track_types import TrackerConfig
from uav_predict.tracker import Tracker


@dataclass(frozen=True)
class Forecast:
    """One track's forecast, made at the frame ``stamp_ns``, for the next ``N`` frames.

    Attributes:
        track_id: The id the detection came with.
        stamp_ns: The frame it was made at, integer nanoseconds.
        mean_px: ``[N, K, 2]`` component means, pixels (step 1 = the next frame).
        cov_px2: ``[N, K, 2, 2]`` component covariances, px².
        weight: ``[N, K]`` mixture weights (each step's sum to 1).
        source: The predictor that made it: the model, or the Kalman filter while the
            track is shorter than the model needs.
        points: Frames of the track it was conditioned on (detected or missed).
        coast: Frames since the track's last detection: 0 for a forecast made at a
            detection, ``c > 0`` while the track coasts through ``c`` missed frames.
    """

    track_id: Hashable
    stamp_ns: int
    mean_px: np.ndarray
    cov_px2: np.ndarray
    weight: np.ndarray
    source: str
    points: int
    coast: int = 0

    @property
    def coasting(self) -> bool:
        """True for a forecast made at a frame that missed the target."""
        return self.coast > 0

    @property
    def point_px(self) -> np.ndarray:
        """``[N, 2]`` the mixture mean of each step, pixels (the point forecast)."""
        return np.einsum('nk,nkd->nd', self.weight, self.mean_px)


class OnlinePredictor:
    """Per-camera tracks of detections and their forecasts, frame by frame.

    Args:
        model: The learned predictor (None: the Kalman filter for every track).
        fallback: The predictor for short tracks (the model's own fallback by default).
        config: Track settings (gap, history, self-scoring, capacity).
        description: What predicts, in words (set by :meth:`load`).
    """

    def __init__(self, model: Predictor | None, fallback: Predictor, *,
                 config: TrackerConfig | None = None, description: str = '') -> None:
        self.tracker = Tracker(config or TrackerConfig(), model, fallback)
        self.description = description or (model or fallback).name
        # the tracker keeps an integer label per track: each id's, both ways
        self._label_of: dict[Hashable, int] = {}
        self._id_of: dict[int, Hashable] = {}
        self._next_label = 0

    @classmethod
    def load(cls, model_dir: str | Path | None = None, *, use_model: bool = True,
             config: TrackerConfig | None = None, torch_threads: int | None = 1
             ) -> OnlinePredictor:
        """The shipped default model (or the one in ``model_dir``), like the node loads it.

        A model that cannot be loaded is replaced by the Kalman filter, as in the node;
        :attr:`description` says so and :attr:`uses_model` is False.
        """
        model, fallback, description = load_online_models(
            model_dir, use_model=use_model, torch_threads=torch_threads)
        return cls(model, fallback, config=config, description=description)

    @property
    def uses_model(self) -> bool:
        """True if a learned model answers long enough tracks."""
        return self.tracker.model is not None

    @property
    def horizon(self) -> int:
        """Future frames of every forecast."""
        return (self.tracker.model or self.tracker.fallback).horizon

    def set_image(self, camera: str, width_px: float, height_px: float) -> None:
        """The image size of ``camera`` (needed only by models that read the image
        position; the shipped default does not)."""
        self.tracker.set_image_frame(camera, (width_px / 2.0, height_px / 2.0), width_px)

    def step(self, stamp_ns: int, detections: Mapping[Hashable, Sequence[float]],
             camera: str = 'camera') -> dict[Hashable, Forecast]:
        """Apply one frame of ``camera``: ``{track id: (u, v) pixels}`` of every target
        detected at ``stamp_ns`` (integer nanoseconds, increasing per camera); a live track
        whose id is absent coasts, ``(nan, nan)`` ends the id's track.

        Returns:
            ``{track id: Forecast}`` for every detection and every coasting track that got
            one (detections first, in input order).

        Raises:
            UavPredictError: If ``stamp_ns`` is not an integer or a position is not two
                numbers.
        """
        if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, int | np.integer):
            msg = f'stamp_ns must be integer nanoseconds, got {stamp_ns!r}'
            raise UavPredictError(msg)
        ids = list(detections)
        try:
            uv_px = np.array([detections[i] for i in ids], dtype=float).reshape(len(ids), 2)
        except (TypeError, ValueError):
            msg = f'detections must map each track id to (u, v) pixels, got {detections!r}'
            raise UavPredictError(msg) from None
        keys = [f'{camera}\0{track_id!r}' for track_id in ids]
        labels = np.array([self._label(track_id) for track_id in ids], dtype=np.int64)
        made: list[tuple[int, Forecast]] = []
        for batch in self.tracker.step_frame(camera, int(stamp_ns), camera, keys, uv_px,
                                             labels):
            prediction = batch.prediction
            for j, (position, label) in enumerate(zip(batch.positions.tolist(),
                                                      batch.labels.tolist(), strict=True)):
                track_id = self._id_of[label]
                made.append((position, Forecast(
                    track_id, int(stamp_ns), prediction.mean_px[j], prediction.cov_px2[j],
                    prediction.weight[j], batch.source, int(batch.lengths[j]),
                    int(batch.coast[j]))))
        made.sort(key=lambda item: item[0])
        return {forecast.track_id: forecast for _, forecast in made}

    def _label(self, track_id: Hashable) -> int:
        """The integer label of ``track_id`` (labels of ended tracks are forgotten when
        there are twice as many as live tracks, so ever-new ids cannot grow the maps)."""
        label = self._label_of.get(track_id)
        if label is None:
            if len(self._id_of) > 2 * max(self.tracker.live_count, 512):
                live = set(self.tracker.live_labels())
                self._id_of = {k: v for k, v in self._id_of.items() if k in live}
                self._label_of = {v: k for k, v in self._id_of.items()}
            label = self._next_label
            self._next_label += 1
            self._label_of[track_id] = label
            self._id_of[label] = track_id
        return label
