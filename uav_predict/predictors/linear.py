"""Linear-extrapolation baselines: a least-squares line, and the last-two-points velocity.

Both treat the observed track as a straight line at constant speed plus independent,
identically distributed noise on every point (per axis, variance ``s^2``), estimate ``s^2``
from how far the observed points stray from that line, and propagate it through the
extrapolation formula. The covariances are therefore calibrated only for truly linear
motion; for real manoeuvres they are too narrow, which the NLL and coverage columns show.
``s`` is floored at ``min_sigma_px`` (default 1.5 px, the annotation noise assumed by the
Kalman filter) so exactly collinear (interpolated) labels do not give a zero covariance.

- ``linear`` (:class:`LinearLeastSquares`): per axis ``p(t) = a + b t`` fitted by ordinary
  least squares to the ``T`` observed points at ``t = 0..T-1``; ``s^2`` = residual sum of
  squares / ``(T - 2)``; the variance at ``t* = T - 1 + n`` is the classical OLS prediction
  variance ``s^2 (1 + 1/T + (t* - t_mean)^2 / S_tt)``.
- ``linear_last2`` (:class:`LinearLastTwo`): velocity ``p[T-1] - p[T-2]``, mean
  ``p[T-1] + n (p[T-1] - p[T-2])``; ``s^2`` = mean squared second difference / 6 (a second
  difference of i.i.d. noise has variance ``6 s^2``); the variance at step ``n`` is
  ``s^2 ((1 + n)^2 + n^2)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uav_predict.predictors.last_point import BaselineConfig, ClosedFormBaseline, Detections


@dataclass(frozen=True)
class LinearConfig(BaselineConfig):
    """Settings of the linear predictors.

    Attributes:
        horizon: Future steps predicted.
        min_sigma_px: Floor of the per-point noise scale ``s``, pixels.
    """


class LinearLeastSquares(ClosedFormBaseline):
    """Least-squares line through the observed points, extrapolated (``linear``)."""

    name = 'linear'
    min_observations = 2
    reads_gaps = True
    config_class = LinearConfig

    def _extrapolate(self, seen: Detections, now: int
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = seen.count.astype(float)[:, None]  # [B, 1]
        t_mean = np.where(seen.valid, seen.frames, 0.0).sum(axis=1, keepdims=True) / n
        t_centered = np.where(seen.valid, seen.frames - t_mean, 0.0)  # [B, T] frames
        s_tt = np.sum(t_centered ** 2, axis=1, keepdims=True)  # [B, 1]
        mean_point = seen.points.sum(axis=1) / n  # [B, 2] px (0 beyond the detections)
        sloped = s_tt > 0  # (one detection left by misses: no slope)
        divisor = np.where(sloped, s_tt, 1.0)
        slope = np.einsum('bt,btd->bd', t_centered, seen.points) / divisor
        fitted = mean_point[:, None, :] + t_centered[..., None] * slope[:, None, :]
        residual = np.where(seen.valid[..., None], seen.points - fitted, 0.0)
        noise_sq = np.where(n > 2, np.sum(residual ** 2, axis=1) / np.maximum(n - 2, 1), 0.0)
        future_t = now + np.arange(1, self.horizon + 1, dtype=float) - t_mean  # [B, N]
        mean = mean_point[:, None, :] + future_t[..., None] * slope[:, None, :]
        inflation = 1.0 + 1.0 / n + np.where(sloped, future_t ** 2 / divisor, 0.0)  # [B, N]
        return mean, noise_sq, inflation


class LinearLastTwo(ClosedFormBaseline):
    """Constant velocity from the last two observed points (``linear_last2``)."""

    name = 'linear_last2'
    min_observations = 2
    reads_gaps = True
    config_class = LinearConfig

    def _extrapolate(self, seen: Detections, now: int
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        (last, at), (before, then) = seen.last(), seen.last(2)
        two = seen.count >= 2
        # px/frame, across the misses between the two
        velocity = np.where(two[:, None], (last - before) / np.where(two, at - then, 1.0)[:, None],
                            0.0)
        steps = (now - at)[:, None] + np.arange(1, self.horizon + 1, dtype=float)  # [B, N]
        mean = last[:, None, :] + steps[..., None] * velocity[:, None, :]
        p = seen.points
        triples = seen.valid[:, 2:]  # [B, T - 2] three consecutive detections
        second = np.where(triples[..., None], p[:, 2:] - 2.0 * p[:, 1:-1] + p[:, :-2], 0.0)
        noise_sq = np.where((seen.count >= 3)[:, None], np.sum(second ** 2, axis=1)
                            / np.maximum(seen.count - 2, 1)[:, None] / 6.0, 0.0)  # [B, 2] px^2
        inflation = (1.0 + steps) ** 2 + steps ** 2  # [B, N]
        return mean, noise_sq, inflation
