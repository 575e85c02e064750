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

from uav_predict.predictors.base import Prediction
from uav_predict.predictors.last_point import check_observed, diagonal_cov
from uav_synth.configuration import require


@dataclass(frozen=True)
class LinearConfig:
    """Settings of the linear predictors.

    Attributes:
        horizon: Future steps predicted.
        min_sigma_px: Floor of the per-point noise scale ``s``, pixels.
    """

    horizon: int = 12
    min_sigma_px: float = 1.5

    def __post_init__(self) -> None:
        require(isinstance(self.horizon, int) and self.horizon >= 1, 'horizon', self.horizon,
                'an integer >= 1')
        require(bool(np.isfinite(self.min_sigma_px)) and self.min_sigma_px > 0, 'min_sigma_px',
                self.min_sigma_px, 'a finite number > 0')


class LinearLeastSquares:
    """Least-squares line through the observed points, extrapolated (``linear``)."""

    name = 'linear'
    min_observations = 2

    def __init__(self, config: LinearConfig | None = None) -> None:
        self.config = config or LinearConfig()
        self.horizon = self.config.horizon

    def predict(self, observed_px: np.ndarray) -> Prediction:
        """See :class:`uav_predict.predictors.base.Predictor`."""
        observed = check_observed(observed_px, self.min_observations, self.name)
        B, T, _ = observed.shape
        t = np.arange(T, dtype=float)
        t_centered = t - t.mean()  # [T] frames
        s_tt = float(np.sum(t_centered ** 2))
        mean_point = observed.mean(axis=1)  # [B, 2] px
        slope = np.einsum('t,btd->bd', t_centered, observed) / s_tt  # [B, 2] px/frame
        fitted = mean_point[:, None, :] + t_centered[None, :, None] * slope[:, None, :]
        if T > 2:
            noise_sq = np.sum((observed - fitted) ** 2, axis=1) / (T - 2)  # [B, 2] px^2
        else:
            noise_sq = np.zeros((B, 2))
        noise_sq = np.maximum(noise_sq, self.config.min_sigma_px ** 2)
        future_t = (T - 1 + np.arange(1, self.horizon + 1, dtype=float)) - t.mean()  # [N]
        mean = mean_point[:, None, :] + future_t[None, :, None] * slope[:, None, :]
        inflation = 1.0 + 1.0 / T + future_t ** 2 / s_tt  # [N]
        var = noise_sq[:, None, :] * inflation[None, :, None]  # [B, N, 2] px^2
        return Prediction.gaussian(mean, diagonal_cov(var))


class LinearLastTwo:
    """Constant velocity from the last two observed points (``linear_last2``)."""

    name = 'linear_last2'
    min_observations = 2

    def __init__(self, config: LinearConfig | None = None) -> None:
        self.config = config or LinearConfig()
        self.horizon = self.config.horizon

    def predict(self, observed_px: np.ndarray) -> Prediction:
        """See :class:`uav_predict.predictors.base.Predictor`."""
        observed = check_observed(observed_px, self.min_observations, self.name)
        B, T, _ = observed.shape
        velocity = observed[:, -1] - observed[:, -2]  # [B, 2] px/frame
        steps = np.arange(1, self.horizon + 1, dtype=float)  # [N]
        mean = observed[:, -1:, :] + steps[None, :, None] * velocity[:, None, :]
        if T >= 3:
            second = observed[:, 2:] - 2.0 * observed[:, 1:-1] + observed[:, :-2]
            noise_sq = np.mean(second ** 2, axis=1) / 6.0  # [B, 2] px^2
        else:
            noise_sq = np.zeros((B, 2))
        noise_sq = np.maximum(noise_sq, self.config.min_sigma_px ** 2)
        inflation = (1.0 + steps) ** 2 + steps ** 2  # [N]
        var = noise_sq[:, None, :] * inflation[None, :, None]
        return Prediction.gaussian(mean, diagonal_cov(var))
