"""Test support for the ensemble tests: members that differ from each other."""

from __future__ import annotations

import torch

from uav_predict.model import MdnLstm, ModelConfig
from uav_predict.predictors.rnn_mdn import RnnMdnPredictor


def perturbed_member(seed: int, **config: object) -> RnnMdnPredictor:
    """A member whose every weight is far from the small initial head (so that members
    differ in means, covariances and mixture weights alike)."""
    torch.manual_seed(seed)
    model = MdnLstm(ModelConfig(**config))
    with torch.no_grad():
        for parameter in model.parameters():
            parameter.add_(0.3 * torch.randn_like(parameter))
    return RnnMdnPredictor(model)
