"""The one predictor interface shared by the evaluation, the online tracker and the ROS node.

Storage convention: all arrays are image coordinates in pixels, ``(u, v)`` with u to the right
and v down, in the frame of the sensor the observations came from. A prediction is a Gaussian
mixture per future step: ``K`` components with means, full 2x2 covariances and weights
(``K = 1`` for the Kalman filter and the paper's RNN-MDN).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from uav_predict.errors import UavPredictError


def weighted_mean(weight: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``[..., 2]``: ``points [..., K, 2]`` averaged with ``weight [..., K]`` (broadcast),
    coordinate by coordinate: numpy's inner loop then runs along ``K``, not along the pair,
    which is several times faster on a frame's many forecasts than one product over both."""
    shape = (weight.shape[:-1] if weight.shape == points.shape[:-1]  # (the common case)
             else np.broadcast(weight, points[..., 0]).shape[:-1])
    out = np.empty((*shape, 2), dtype=np.result_type(weight, points))
    for d in (0, 1):
        np.einsum('...k,...k->...', weight, points[..., d], out=out[..., d])
    return out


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
        return weighted_mean(self.weight, self.mean_px)

    def moment_matched_cov_px2(self) -> np.ndarray:
        """``[B, N, 2, 2]`` covariance of the whole mixture (law of total covariance)."""
        mean = self.point_px()
        diff = self.mean_px - mean[:, :, None, :]
        spread = np.einsum('bnk,bnki,bnkj->bnij', self.weight, diff, diff)
        within = np.einsum('bnk,bnkij->bnij', self.weight, self.cov_px2)
        return within + spread

    def finite_rows(self) -> np.ndarray:
        """``[B]`` bool: True for each track whose forecast is finite throughout."""
        B = self.batch
        return (np.isfinite(self.mean_px.reshape(B, -1)).all(axis=1)
                & np.isfinite(self.cov_px2.reshape(B, -1)).all(axis=1)
                & np.isfinite(self.weight.reshape(B, -1)).all(axis=1))

    def is_finite(self) -> bool:
        """True if every mean, covariance and weight is finite."""
        return bool(np.isfinite(self.mean_px).all() and np.isfinite(self.cov_px2).all()
                    and np.isfinite(self.weight).all())

    def select(self, index: np.ndarray | slice) -> Prediction:
        """The predictions of a subset of tracks."""
        return Prediction(self.mean_px[index], self.cov_px2[index], self.weight[index])

    @staticmethod
    def gaussian(mean_px: np.ndarray, cov_px2: np.ndarray) -> Prediction:
        """A single-component prediction from ``[B, N, 2]`` means and ``[B, N, 2, 2]`` covs."""
        B, N, _ = mean_px.shape
        return Prediction(mean_px[:, :, None, :], cov_px2[:, :, None, :, :],
                          np.ones((B, N, 1), dtype=mean_px.dtype))


def stack_predictions(parts: Sequence[Prediction]) -> Prediction:
    """The forecasts of ``parts`` (one horizon) as one batch, in order; parts with fewer
    components get zero-weight copies of their last one (the mixtures are unchanged)."""
    K = max(p.components for p in parts)
    if all(p.components == K for p in parts):  # (the common case: simply joined)
        return Prediction(np.concatenate([p.mean_px for p in parts]),
                          np.concatenate([p.cov_px2 for p in parts]),
                          np.concatenate([p.weight for p in parts]))

    def padded(array: np.ndarray, p: Prediction) -> np.ndarray:
        extra = K - p.components
        if extra == 0:
            return array
        return np.concatenate([array, np.repeat(array[:, :, -1:], extra, axis=2)], axis=2)

    weights = [np.concatenate([p.weight, np.zeros((p.batch, p.horizon, K - p.components))],
                              axis=2) for p in parts]
    return Prediction(np.concatenate([padded(p.mean_px, p) for p in parts]),
                      np.concatenate([padded(p.cov_px2, p) for p in parts]),
                      np.concatenate(weights))


@dataclass(frozen=True)
class ImageFrames:
    """Where in its image each of ``B`` tracks is seen: the image's centre and width.

    Only models that use the image position (``ModelConfig.position_input``) need it; the
    others ignore it. The centre is the principal point when the intrinsics are known (a
    ``sensor_msgs/CameraInfo``, a synthetic dataset) and the middle of the image otherwise
    (annotations only give the image size).

    Attributes:
        centre_px: ``[B, 2]`` pixels.
        width_px: ``[B]`` pixels, positive.
    """

    centre_px: np.ndarray
    width_px: np.ndarray

    def __post_init__(self) -> None:
        centre, width = np.asarray(self.centre_px, float), np.asarray(self.width_px, float)
        if centre.ndim != 2 or centre.shape[1] != 2 or width.shape != (centre.shape[0],):
            msg = (f'image frames need centre_px [B, 2] and width_px [B], got '
                   f'{centre.shape} and {width.shape}')
            raise UavPredictError(msg)
        bad = ~(np.isfinite(centre).all(axis=1) & np.isfinite(width) & (width > 0))
        if bad.any():
            msg = (f'image frames of track(s) {np.flatnonzero(bad)[:10].tolist()} are unknown '
                   f'or invalid (centre {centre[bad][0].tolist()}, width {width[bad][0]}); '
                   'the image size is needed')
            raise UavPredictError(msg)
        object.__setattr__(self, 'centre_px', centre)
        object.__setattr__(self, 'width_px', width)

    def __len__(self) -> int:
        return int(self.width_px.shape[0])

    @staticmethod
    def of_size(size_px: np.ndarray) -> ImageFrames:
        """Frames from ``[B, 2]`` image sizes ``(width, height)``, centred in the image."""
        size = np.asarray(size_px, float).reshape(-1, 2)
        return ImageFrames(size / 2.0, size[:, 0])

    def select(self, index: np.ndarray | slice) -> ImageFrames:
        """The frames of a subset of tracks."""
        return ImageFrames(self.centre_px[index], self.width_px[index])

    def position_features(self, observed_px: np.ndarray) -> np.ndarray:
        """``[B, T, 2]``: each observed point's offset from the centre in image widths,
        clipped to ``[-1, 1]``."""
        offset = (np.asarray(observed_px, float) - self.centre_px[:, None, :])
        return np.clip(offset / self.width_px[:, None, None], -1.0, 1.0)


def is_learned(predictor: object) -> bool:
    """True if ``predictor`` is a trained model (see :class:`Predictor`)."""
    return bool(getattr(predictor, 'learned', False))


def uses_image_position(predictor: object) -> bool:
    """True if ``predictor`` needs :class:`ImageFrames` (a ``position_input`` model)."""
    return bool(getattr(predictor, 'position_input', False))


@runtime_checkable
class Predictor(Protocol):
    """What every model offers.

    Attributes:
        name: Short identifier used in metrics tables (``rnn_mdn``, ``kalman_cv``, ...).
        min_observations: The fewest observed points ``predict`` accepts.
        horizon: ``N``, the number of future steps predicted.

    A predictor with ``reads_gaps = True`` also accepts windows with missed frames (NaN rows,
    the last row the current frame; :mod:`uav_predict.predictors.gaps`); the online tracker
    gives a coasting track only to such a predictor. One with ``learned = True`` is a trained
    model: evaluations report the share of forecasts it made (not its fallback).
    """

    name: str
    min_observations: int
    horizon: int

    def predict(self, observed_px: np.ndarray, frames: ImageFrames | None = None
                ) -> Prediction:
        """Predict the next ``horizon`` positions.

        Args:
            observed_px: ``[B, T, 2]`` observed positions, oldest first, one per frame,
                finite (or NaN rows, see above), with ``T >= min_observations``.
            frames: The image frame of each track (``B`` of them); models that do not use the
                image position ignore it, those that do raise without it.

        Returns:
            The prediction for each of the ``B`` tracks, steps ``1..horizon`` after the last
            observation.
        """
        ...
