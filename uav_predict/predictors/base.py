"""The one predictor interface shared by the evaluation, the online tracker and the ROS node.

Storage convention: all arrays are image coordinates in pixels, ``(u, v)`` with u to the right
and v down, in the frame of the sensor the observations came from. A prediction is a Gaussian
mixture per future step: ``K`` components with means, full 2x2 covariances and weights
(``K = 1`` for the Kalman filter and the paper's RNN-MDN).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from uav_predict.errors import UavPredictError


@dataclass(frozen=True)
class Prediction:
    """Gaussian-mixture predictions of ``N`` future positions for ``B`` tracks.

    Attributes:
        mean_px: ``[B, N, K, 2]`` component means, pixels.
        cov_px2: ``[B, N, K, 2, 2]`` component covariances, pixels squared (symmetric,
            positive definite).
        weight: ``[B, N, K]`` mixture weights, summing to 1 over ``K``.
    """

    mean_px: np.ndarray
    cov_px2: np.ndarray
    weight: np.ndarray

    def __post_init__(self) -> None:
        B, N, K, two = self.mean_px.shape
        if two != 2 or self.cov_px2.shape != (B, N, K, 2, 2) or self.weight.shape != (B, N, K):
            msg = (f'inconsistent prediction shapes: mean {self.mean_px.shape}, '
                   f'cov {self.cov_px2.shape}, weight {self.weight.shape}')
            raise UavPredictError(msg)

    @property
    def batch(self) -> int:
        return int(self.mean_px.shape[0])

    @property
    def horizon(self) -> int:
        return int(self.mean_px.shape[1])

    @property
    def components(self) -> int:
        return int(self.mean_px.shape[2])

    def point_px(self) -> np.ndarray:
        """``[B, N, 2]`` point forecast: the mixture mean."""
        return np.einsum('bnk,bnkd->bnd', self.weight, self.mean_px)

    def moment_matched_cov_px2(self) -> np.ndarray:
        """``[B, N, 2, 2]`` covariance of the whole mixture (law of total covariance)."""
        mean = self.point_px()
        diff = self.mean_px - mean[:, :, None, :]
        spread = np.einsum('bnk,bnki,bnkj->bnij', self.weight, diff, diff)
        within = np.einsum('bnk,bnkij->bnij', self.weight, self.cov_px2)
        return within + spread

    def select(self, index: np.ndarray | slice) -> Prediction:
        """The predictions of a subset of tracks."""
        return Prediction(self.mean_px[index], self.cov_px2[index], self.weight[index])

    @staticmethod
    def gaussian(mean_px: np.ndarray, cov_px2: np.ndarray) -> Prediction:
        """A single-component prediction from ``[B, N, 2]`` means and ``[B, N, 2, 2]`` covs."""
        B, N, _ = mean_px.shape
        return Prediction(mean_px[:, :, None, :], cov_px2[:, :, None, :, :],
                          np.ones((B, N, 1), dtype=mean_px.dtype))


@runtime_checkable
class Predictor(Protocol):
    """What every model offers.

    Attributes:
        name: Short identifier used in metrics tables (``rnn_mdn``, ``kalman_cv``, ...).
        min_observations: The fewest observed points ``predict`` accepts.
        horizon: ``N``, the number of future steps predicted.
    """

    name: str
    min_observations: int
    horizon: int

    def predict(self, observed_px: np.ndarray) -> Prediction:
        """Predict the next ``horizon`` positions.

        Args:
            observed_px: ``[B, T, 2]`` observed positions, oldest first, one per frame,
                finite, with ``T >= min_observations``.

        Returns:
            The prediction for each of the ``B`` tracks, steps ``1..horizon`` after the last
            observation.
        """
        ...
