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
from uav_predict.predictors.gaps import present_rows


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


@dataclass(frozen=True)
class Detections:
    """A batch's detections, oldest first, packed to the front of each row (what the
    closed-form baselines read: a window with misses is the same detections at later frames).

    Attributes:
        points: ``[B, T, 2]`` px, row ``b``'s detections in its first ``count[b]`` places
            (0 beyond).
        frames: ``[B, T]`` the frame index of each (0 beyond ``count``).
        count: ``[B]`` detections per row, at least 1.
        valid: ``[B, T]`` True in the first ``count`` places.
    """

    points: np.ndarray
    frames: np.ndarray
    count: np.ndarray
    valid: np.ndarray

    @staticmethod
    def of(observed: np.ndarray, present: np.ndarray | None = None) -> Detections:
        """The detections of ``observed [B, T, 2]`` (``present [B, T]``: which rows are
        detections; None: all)."""
        B, T, _ = observed.shape
        if present is None:
            return Detections(observed, np.broadcast_to(np.arange(T, dtype=float), (B, T)),
                              np.full(B, T), np.ones((B, T), dtype=bool))
        order = np.argsort(~present, axis=1, kind='stable')  # detections first, in order
        count = present.sum(axis=1)
        valid = np.arange(T)[None, :] < count[:, None]
        points = np.where(valid[..., None], np.take_along_axis(observed, order[..., None], 1),
                          0.0)
        return Detections(points, np.where(valid, order, 0).astype(float), count, valid)

    def last(self, back: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """``([B, 2] px, [B] frame)`` of each row's ``back``-th last detection (rows with
        fewer detections: their first)."""
        k = np.maximum(self.count - back, 0)
        rows = np.arange(k.size)
        return self.points[rows, k], self.frames[rows, k]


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

    def _extrapolate(self, seen: Detections, now: int
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The forecast of each row's detections ``seen`` from frame ``now`` (at or after
        its last detection; ``now = T - 1`` and every frame detected for a window without
        misses).

        Returns:
            ``[B, N, 2]`` px means, ``[B, 2]`` px^2 per-axis noise variance before the floor,
            and ``[B, N]`` the factor that variance is multiplied by at each future step.
        """
        raise NotImplementedError

    def predict(self, observed_px: np.ndarray, frames: ImageFrames | None = None
                ) -> Prediction:
        """See :class:`uav_predict.predictors.base.Predictor` (``frames`` is not used). A
        window with misses is read as its detections at their frames, every row at once."""
        observed = check_observed(observed_px, self.min_observations, self.name, gaps=True)
        T = observed.shape[1]
        present = None if np.isfinite(observed).all() else present_rows(observed, self.name)
        mean, noise_sq, inflation = self._extrapolate(Detections.of(observed, present), T - 1)
        noise_sq = np.maximum(noise_sq, self.config.min_sigma_px ** 2)
        var = noise_sq[:, None, :] * inflation[:, :, None]  # [B, N, 2] px^2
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

    def _extrapolate(self, seen: Detections, now: int
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        N = self.horizon
        last, at = seen.last()
        mean = np.repeat(last[:, None, :], N, axis=1)  # [B, N, 2] px
        # [B, 2] px^2 mean squared displacement per frame (a random walk's, across a miss)
        pairs = seen.valid[:, 1:]  # [B, T - 1] consecutive detections
        gaps = np.where(pairs, np.diff(seen.frames, axis=1), 1.0)[..., None]
        moves = np.where(pairs[..., None], np.diff(seen.points, axis=1) ** 2 / gaps, 0.0)
        many = seen.count >= 2
        step_sq = np.where(many[:, None], moves.sum(axis=1)
                           / np.maximum(seen.count - 1, 1)[:, None], 0.0)
        steps = (now - at)[:, None] + np.arange(1, N + 1, dtype=float)  # [B, N]
        return mean, step_sq, steps ** 2
