"""The zero-velocity baseline: every future position equals the last observation.

It is the floor every model must beat. Its uncertainty model: each future step may repeat a
displacement as large as the typical observed one, so the per-axis variance at step ``n`` is
``n^2 * s^2`` with ``s^2`` the mean squared per-frame displacement over the observed points on
that axis (the variance of a constant but unknown velocity of that size), floored at
``min_sigma_px^2`` so a hovering target does not get a zero covariance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uav_common.configuration import require
from uav_predict.errors import UavPredictError
from uav_predict.predictors.base import ImageFrames, Prediction
from uav_predict.predictors.gaps import present_groups, present_rows


def check_observed(observed_px: np.ndarray, min_observations: int, name: str, *,
                   gaps: bool = False) -> np.ndarray:
    """``observed_px`` as a float ``[B, T, 2]`` array, validated against the Predictor contract.

    ``gaps``: NaN rows (missed frames, :mod:`uav_predict.predictors.gaps`) are accepted; the
    caller checks them with :func:`~uav_predict.predictors.gaps.present_rows`.

    Raises:
        UavPredictError: If the shape is wrong, ``T < min_observations`` or a value is not
            finite (not NaN, with ``gaps``).
    """
    observed = np.asarray(observed_px, dtype=float)
    if observed.ndim != 3 or observed.shape[2] != 2:
        msg = f'{name}: observed_px must be [B, T, 2] pixels, got shape {observed.shape}'
        raise UavPredictError(msg)
    if observed.shape[1] < min_observations:
        msg = (f'{name}: needs at least {min_observations} observed points, '
               f'got {observed.shape[1]}')
        raise UavPredictError(msg)
    if not np.all(np.isfinite(observed) | (gaps & np.isnan(observed))):
        msg = f'{name}: observed_px contains NaN or inf'
        raise UavPredictError(msg)
    return observed


def diagonal_cov(var_px2: np.ndarray) -> np.ndarray:
    """``[..., 2, 2]`` diagonal covariances from ``[..., 2]`` per-axis variances."""
    cov = np.zeros((*var_px2.shape, 2), dtype=float)
    cov[..., 0, 0] = var_px2[..., 0]
    cov[..., 1, 1] = var_px2[..., 1]
    return cov


@dataclass(frozen=True)
class BaselineConfig:
    """Settings shared by the closed-form baselines (this one and :mod:`.linear`).

    Attributes:
        horizon: Future steps predicted.
        min_sigma_px: Floor of the noise scale the baseline estimates, pixels.
    """

    horizon: int = 12
    min_sigma_px: float = 1.5

    def __post_init__(self) -> None:
        require(isinstance(self.horizon, int) and self.horizon >= 1, 'horizon', self.horizon,
                'an integer >= 1')
        require(bool(np.isfinite(self.min_sigma_px)) and self.min_sigma_px > 0, 'min_sigma_px',
                self.min_sigma_px, 'a finite number > 0')


class ClosedFormBaseline:
    """A baseline whose forecast is a mean plus an inflated, floored diagonal noise variance.

    Subclasses set ``name``, ``min_observations`` and ``config_class`` and implement
    :meth:`_extrapolate`; :meth:`predict` checks the input and builds the covariances.
    """

    name: str
    min_observations: int
    config_class: type[BaselineConfig] = BaselineConfig

    def __init__(self, config: BaselineConfig | None = None) -> None:
        self.config = config or self.config_class()
        self.horizon = self.config.horizon

    def _extrapolate(self, observed: np.ndarray, t: np.ndarray, now: int
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The forecast of validated detections ``observed`` ``[B, n, 2]`` px made at frames
        ``t [n]`` (increasing), from frame ``now >= t[-1]`` (``t = 0 .. n - 1 = now`` for a
        window without misses).

        Returns:
            ``[B, N, 2]`` px means, ``[B, 2]`` px^2 per-axis noise variance before the floor,
            and ``[N]`` the factor that variance is multiplied by at each future step.
        """
        raise NotImplementedError

    def predict(self, observed_px: np.ndarray, frames: ImageFrames | None = None
                ) -> Prediction:
        """See :class:`uav_predict.predictors.base.Predictor` (``frames`` is not used)."""
        observed = check_observed(observed_px, self.min_observations, self.name, gaps=True)
        B, T, _ = observed.shape
        if np.isfinite(observed).all():
            return self._forecast(observed, np.arange(T), T - 1)
        present = present_rows(observed, self.name)
        N = self.horizon
        mean, cov = np.empty((B, N, 1, 2)), np.empty((B, N, 1, 2, 2))
        for tracks, seen in present_groups(present):
            made = self._forecast(observed[tracks][:, seen], seen, T - 1)
            mean[tracks], cov[tracks] = made.mean_px, made.cov_px2
        return Prediction(mean, cov, np.ones((B, N, 1)))

    def _forecast(self, observed: np.ndarray, t: np.ndarray, now: int) -> Prediction:
        mean, noise_sq, inflation = self._extrapolate(observed, t, now)
        noise_sq = np.maximum(noise_sq, self.config.min_sigma_px ** 2)
        var = noise_sq[:, None, :] * inflation[None, :, None]  # [B, N, 2] px^2
        return Prediction.gaussian(mean, diagonal_cov(var))


@dataclass(frozen=True)
class LastPointConfig(BaselineConfig):
    """Settings of :class:`LastPoint`.

    Attributes:
        horizon: Future steps predicted.
        min_sigma_px: Floor of the per-step displacement scale, pixels.
    """


class LastPoint(ClosedFormBaseline):
    """Zero-velocity predictor (``last_point``)."""

    name = 'last_point'
    min_observations = 1
    reads_gaps = True
    config_class = LastPointConfig

    def _extrapolate(self, observed: np.ndarray, t: np.ndarray, now: int
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        B, n, _ = observed.shape
        N = self.horizon
        mean = np.repeat(observed[:, -1:, :], N, axis=1)  # [B, N, 2] px
        # [B, 2] px^2 mean squared displacement per frame (a random walk's, across a miss)
        gaps = np.diff(t).astype(float)[None, :, None]
        step_sq = (np.mean(np.diff(observed, axis=1) ** 2 / gaps, axis=1) if n >= 2
                   else np.zeros((B, 2)))
        steps = now - t[-1] + np.arange(1, N + 1, dtype=float)
        return mean, step_sq, steps ** 2
