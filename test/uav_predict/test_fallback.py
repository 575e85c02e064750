"""FallbackPredictor never returns a non-finite prediction."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
import torch

from uav_predict.errors import UavPredictError
from uav_predict.model import MdnLstm, ModelConfig
from uav_predict.predictors.fallback import FallbackPredictor
from uav_predict.predictors.kalman import KalmanCV
from uav_predict.predictors.rnn_mdn import RnnMdnPredictor


def broken_model() -> RnnMdnPredictor:
    """A real (small) LSTM-MDN whose weights are NaN: it returns NaN predictions."""
    torch.manual_seed(0)
    config = ModelConfig(observed=4, horizon=12, embedding_size=8, hidden_size=8, head_size=8)
    model = RnnMdnPredictor(MdnLstm(config), num_threads=1)
    with torch.no_grad():
        for p in model.model.parameters():
            p.fill_(math.nan)
    return model


def test_a_non_finite_primary_is_replaced_by_the_kalman_filter(caplog):
    caplog.set_level(logging.WARNING, logger='uav_predict.predictors.fallback')
    predictor = FallbackPredictor(broken_model())
    observed = np.cumsum(np.ones((3, 6, 2)), axis=1) + 100.0
    for _ in range(2):
        pred = predictor.predict(observed)
    np.testing.assert_allclose(pred.mean_px, KalmanCV().predict(observed).mean_px)
    assert sum('rnn_mdn failed' in r.getMessage() for r in caplog.records) == 1  # once


def test_a_fallback_that_cannot_forecast_raises_instead_of_returning_inf():
    predictor = FallbackPredictor(None)
    with pytest.raises(UavPredictError, match='not finite'):
        predictor.predict(np.array([[[1e308, 1.0], [-1e308, 1.0]]]))
    with pytest.raises(UavPredictError, match='not finite'):  # also behind a failing primary
        FallbackPredictor(broken_model()).predict(np.array([[[1e308, 1.0], [-1e308, 1.0]] * 2]))
