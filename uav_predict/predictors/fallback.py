"""A predictor that falls back to the Kalman filter when its primary model cannot answer.

The online node wraps its model in :class:`FallbackPredictor` so that it always predicts:
the constant-velocity Kalman filter (:class:`~uav_predict.predictors.kalman.KalmanCV`) takes
over whenever

- no primary model was given (none configured, or none shipped),
- the primary model failed to load (:class:`~uav_predict.errors.CheckpointError`), or
- a track has fewer observed points than the primary model needs (a young track), or
- the primary raised, or returned a prediction with a non-finite value, for this batch.

Each reason is logged once (stdlib logging, warning level), not on every call. The fallback
is configured with the primary's horizon so both produce predictions of the same shape.
:meth:`FallbackPredictor.predict` never returns a non-finite value: if the fallback cannot
make a finite prediction either, it raises :class:`~uav_predict.errors.UavPredictError`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np

from uav_predict.errors import CheckpointError, UavPredictError
from uav_predict.predictors.base import (
    ImageFrames,
    Prediction,
    Predictor,
    uses_image_position,
)
from uav_predict.predictors.kalman import KalmanConfig, KalmanCV

LOG = logging.getLogger(__name__)


class FallbackPredictor:
    """``primary`` when it can answer, the Kalman filter otherwise.

    Args:
        primary: The preferred model, or None to always use the fallback.
        fallback: The replacement; by default a :class:`KalmanCV` with the primary's
            horizon (or ``horizon``).
        horizon: Steps to predict when there is no primary.
        reason: Why ``primary`` is None, for the log (e.g. the load error).
    """

    def __init__(self, primary: Predictor | None, fallback: Predictor | None = None, *,
                 horizon: int = 12, reason: str | None = None) -> None:
        self.primary = primary
        self.horizon = primary.horizon if primary is not None else horizon
        self.fallback = fallback or KalmanCV(KalmanConfig(horizon=self.horizon))
        if self.fallback.horizon != self.horizon:
            msg = (f'fallback {self.fallback.name} predicts {self.fallback.horizon} steps, '
                   f'primary {self.horizon}')
            raise ValueError(msg)
        self.name = primary.name if primary is not None else self.fallback.name
        self.min_observations = self.fallback.min_observations
        self.position_input = uses_image_position(primary)
        self._logged: set[str] = set()
        if primary is None:
            self._log_once('no-model', f'no prediction model ({reason or "none given"}); '
                                       f'using {self.fallback.name}')

    @classmethod
    def from_model_dir(cls, model_dir: str | Path | None, *, horizon: int = 12,
                       loader: Callable[[Path], Predictor] | None = None) -> FallbackPredictor:
        """Load the primary model from ``model_dir``, falling back if that is impossible.

        Args:
            model_dir: Model folder (or checkpoint file), or None for no model.
            horizon: Steps to predict if no model loads.
            loader: ``model_dir -> Predictor``; default
                :func:`uav_predict.predictors.rnn_mdn.load_predictor`.
        """
        if model_dir is None:
            return cls(None, horizon=horizon, reason='no model directory configured')
        if loader is None:
            from uav_predict.predictors.rnn_mdn import load_predictor

            loader = load_predictor
        try:
            primary = loader(Path(model_dir))
        except CheckpointError as exc:
            return cls(None, horizon=horizon, reason=f'cannot load {model_dir}: {exc}')
        return cls(primary)

    @property
    def using_fallback(self) -> bool:
        """True when there is no primary model at all."""
        return self.primary is None

    def _log_once(self, key: str, message: str) -> None:
        if key not in self._logged:
            self._logged.add(key)
            LOG.warning('%s', message)

    def predict(self, observed_px: np.ndarray, frames: ImageFrames | None = None
                ) -> Prediction:
        """See :class:`uav_predict.predictors.base.Predictor`; every track in the batch has
        the same length, so the whole batch goes to one model.

        Raises:
            UavPredictError: If the fallback's prediction is not finite (the primary's never
                is returned then), or the input violates the fallback's contract.
        """
        observed = np.asarray(observed_px)
        if self.primary is None:
            return self._checked(self.fallback.predict(observed, frames), self.fallback.name)
        needed = self.primary.min_observations
        if observed.ndim == 3 and observed.shape[1] < needed:
            self._log_once('short', f'{self.primary.name} needs {needed} observed points; '
                                    f'shorter tracks use {self.fallback.name}')
            return self._checked(self.fallback.predict(observed, frames), self.fallback.name)
        try:
            result = self.primary.predict(observed, frames)
            if not result.is_finite():
                msg = 'a non-finite prediction'
                raise UavPredictError(msg)
        except Exception as exc:  # a failing primary degrades to the fallback, like a short track
            self._log_once('failed', f'{self.primary.name} failed ({type(exc).__name__}: '
                                     f'{exc}); such batches use {self.fallback.name}')
            return self._checked(self.fallback.predict(observed, frames), self.fallback.name)
        return result

    @staticmethod
    def _checked(prediction: Prediction, name: str) -> Prediction:
        if not prediction.is_finite():
            msg = f'fallback {name} returned a non-finite prediction'
            raise UavPredictError(msg)
        return prediction

