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

from uav_predict.predictors.last_point import BaselineConfig, ClosedFormBaseline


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

    def _extrapolate(self, observed: np.ndarray, t: np.ndarray, now: int
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        B, n, _ = observed.shape
        frames = t.astype(float)
        t_centered = frames - frames.mean()  # [n] frames
        s_tt = float(np.sum(t_centered ** 2))
        mean_point = observed.mean(axis=1)  # [B, 2] px
        if s_tt > 0:  # (one detection left by misses: no slope)
            slope = np.einsum('t,btd->bd', t_centered, observed) / s_tt  # [B, 2] px/frame
        else:
            slope = np.zeros((B, 2))
        fitted = mean_point[:, None, :] + t_centered[None, :, None] * slope[:, None, :]
        if n > 2:
            noise_sq = np.sum((observed - fitted) ** 2, axis=1) / (n - 2)  # [B, 2] px^2
        else:
            noise_sq = np.zeros((B, 2))
        future_t = (now + np.arange(1, self.horizon + 1, dtype=float)) - frames.mean()  # [N]
        mean = mean_point[:, None, :] + future_t[None, :, None] * slope[:, None, :]
        inflation = 1.0 + 1.0 / n + (future_t ** 2 / s_tt if s_tt > 0 else 0.0 * future_t)  # [N]
        return mean, noise_sq, inflation


class LinearLastTwo(ClosedFormBaseline):
    """Constant velocity from the last two observed points (``linear_last2``)."""

    name = 'linear_last2'
    min_observations = 2
    reads_gaps = True
    config_class = LinearConfig

    def _extrapolate(self, observed: np.ndarray, t: np.ndarray, now: int
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        B, n, _ = observed.shape
        if n >= 2:  # px/frame, across the misses between the two
            velocity = (observed[:, -1] - observed[:, -2]) / float(t[-1] - t[-2])
        else:
            velocity = np.zeros((B, 2))
        steps = now - t[-1] + np.arange(1, self.horizon + 1, dtype=float)  # [N]
        mean = observed[:, -1:, :] + steps[None, :, None] * velocity[:, None, :]
        if n >= 3:
            second = observed[:, 2:] - 2.0 * observed[:, 1:-1] + observed[:, :-2]
            noise_sq = np.mean(second ** 2, axis=1) / 6.0  # [B, 2] px^2
        else:
            noise_sq = np.zeros((B, 2))
        inflation = (1.0 + steps) ** 2 + steps ** 2  # [N]
        return mean, noise_sq, inflation
