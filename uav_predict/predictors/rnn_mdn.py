"""The trained LSTM-MDN behind the :class:`~uav_predict.predictors.base.Predictor` interface.

``predict`` uses the last ``config.observed`` points of each track (the window length the
network was trained on) and returns a Gaussian mixture per future step in pixels. It runs
under ``torch.inference_mode`` in float32 and converts to float64 numpy at the end.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from uav_predict.checkpoint import load_model
from uav_predict.errors import UavPredictError
from uav_predict.model import MdnLstm
from uav_predict.predictors.base import Prediction

MODEL_FILE = 'model.pt'


class RnnMdnPredictor:
    """Predict with a trained :class:`~uav_predict.model.MdnLstm`.

    Args:
        model: The network (put into eval mode here).
        num_threads: If given, ``torch.set_num_threads`` before each call. This is
            process-wide; 1 is usually fastest for the small batches of online tracking.
    """

    name = 'rnn_mdn'

    def __init__(self, model: MdnLstm, *, num_threads: int | None = None) -> None:
        self.model = model.eval()
        self.config = model.config
        self.min_observations = model.config.observed
        self.horizon = model.config.horizon
        self.num_threads = num_threads

    def predict(self, observed_px: np.ndarray) -> Prediction:
        """See :meth:`uav_predict.predictors.base.Predictor.predict`.

        Args:
            observed_px: ``[B, T, 2]`` pixels, finite, ``T >= min_observations``; only the
                last ``min_observations`` points are used.

        Raises:
            UavPredictError: On a wrong shape, too few points or non-finite values.
        """
        observed = np.asarray(observed_px)
        if observed.ndim != 3 or observed.shape[2] != 2:
            msg = f'observed_px must have shape [B, T, 2], got {observed.shape}'
            raise UavPredictError(msg)
        T = self.min_observations
        if observed.shape[1] < T:
            msg = f'{self.name} needs at least {T} observed points, got {observed.shape[1]}'
            raise UavPredictError(msg)
        window = observed[:, -T:]
        if not np.isfinite(window).all():
            bad = np.flatnonzero(~np.isfinite(window).all(axis=(1, 2)))
            msg = f'observed_px has non-finite values in track(s) {bad[:10].tolist()}'
            raise UavPredictError(msg)
        if self.num_threads is not None and torch.get_num_threads() != self.num_threads:
            torch.set_num_threads(self.num_threads)
        with torch.inference_mode():
            # Relative to the last point before the float32 cast: keeps sub-pixel precision
            # at large image coordinates.
            origin = window[:, -1:, :]
            inputs = torch.from_numpy((window - origin).astype(np.float32))
            loc, scale_tril, weight = self.model.predict_px(inputs)
            cov = scale_tril @ scale_tril.transpose(-1, -2)  # [B, N, K, 2, 2] px^2
        mean = loc.numpy().astype(np.float64) + origin[:, :, None, :]
        return Prediction(mean, cov.numpy().astype(np.float64), weight.numpy().astype(np.float64))


def load_predictor(model_dir: str | Path, *, num_threads: int | None = None) -> RnnMdnPredictor:
    """The predictor saved in ``model_dir`` (its ``model.pt``), or in a ``.pt`` file itself.

    Raises:
        CheckpointError: If the checkpoint is missing, corrupt, foreign or mismatched.
    """
    path = Path(model_dir)
    if path.is_dir():
        path = path / MODEL_FILE
    return RnnMdnPredictor(load_model(path), num_threads=num_threads)
