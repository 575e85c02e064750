"""Tests of the LSTM-MDN module: closed-form NLL, shapes, invariances of the representation."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.nn import functional

from uav_common.errors import ConfigError
from uav_predict.errors import UavPredictError
from uav_predict.model import (
    MdnLstm,
    ModelConfig,
    cv_extrapolation_matrix,
    encode_inputs,
    mixture_distribution,
    nll,
    window_scale,
)
from uav_predict.predictors.base import ImageFrames, Predictor
from uav_predict.predictors.rnn_mdn import RnnMdnPredictor


def gaussian_nll(x: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> float:
    """Closed-form -log N(x; mean, cov) of one 2D point."""
    diff = x - mean
    return float(0.5 * diff @ np.linalg.solve(cov, diff)
                 + 0.5 * np.log(np.linalg.det(2 * np.pi * cov)))


def random_walk(rng: np.random.Generator, batch: int, length: int = 8,
                step_px: float = 6.0) -> np.ndarray:
    """``[B, T, 2]`` tracks with steps of several pixels (well above the scale floor)."""
    steps = rng.normal(0.0, step_px, (batch, length, 2)) + rng.normal(0.0, step_px, (batch, 1, 2))
    return rng.uniform(0, 1000, (batch, 1, 2)) + np.cumsum(steps, axis=1)


def constant_head(config: ModelConfig, raw: np.ndarray) -> MdnLstm:
    """A model whose head outputs ``raw [N, K, 6]`` whatever the input."""
    torch.manual_seed(0)
    model = MdnLstm(config).eval()
    with torch.no_grad():
        model.head[-1].weight.zero_()
        model.head[-1].bias.copy_(torch.as_tensor(raw, dtype=torch.float32).reshape(-1))
    return model


def test_nll_equals_closed_form_gaussian() -> None:
    config = ModelConfig(horizon=3, residual=False, components=1, presence_input=False)
    raw = np.zeros((3, 1, 6))
    raw[:, 0, 0:2] = [[0.5, -1.0], [2.0, 0.3], [-0.7, 1.1]]  # means (scaled frame)
    raw[:, 0, 2:4] = [[0.1, -0.4], [1.0, 0.2], [-1.5, 0.0]]  # raw Cholesky diagonals
    raw[:, 0, 4] = [0.3, -0.8, 1.2]  # shape parameters (off-diagonal / second diagonal)
    model = constant_head(config, raw)
    features, _, _ = encode_inputs(torch.randn(4, 8, 2).cumsum(1) * 5, 0.5)
    target = torch.randn(4, 3, 2)
    with torch.no_grad():
        loss = float(nll(model(features), target))

    expected = []
    for n in range(3):
        diagonal = functional.softplus(torch.as_tensor(raw[n, 0, 2:4])).numpy() + 0.01
        L = np.array([[diagonal[0], 0.0], [raw[n, 0, 4] * diagonal[1], diagonal[1]]])
        for b in range(4):
            expected.append(gaussian_nll(target[b, n].numpy(), raw[n, 0, 0:2], L @ L.T))
    assert loss == pytest.approx(np.mean(expected), rel=1e-5)


def test_mixture_nll_equals_closed_form() -> None:
    rng = np.random.default_rng(1)
    loc = rng.normal(size=(2, 3, 3, 2))
    A = rng.normal(size=(2, 3, 3, 2, 2))
    cov = A @ np.swapaxes(A, -1, -2) + 0.5 * np.eye(2)
    logits = rng.normal(size=(2, 3, 3))
    target = rng.normal(size=(2, 3, 2))
    distribution = mixture_distribution(torch.as_tensor(loc),
                                        torch.linalg.cholesky(torch.as_tensor(cov)),
                                        torch.as_tensor(logits))
    weight = np.exp(logits) / np.exp(logits).sum(-1, keepdims=True)
    expected = np.zeros((2, 3))
    for b in range(2):
        for n in range(3):
            density = sum(weight[b, n, k] * np.exp(-gaussian_nll(target[b, n], loc[b, n, k],
                                                                 cov[b, n, k]))
                          for k in range(3))
            expected[b, n] = -np.log(density)
    got = -distribution.log_prob(torch.as_tensor(target)).numpy()
    np.testing.assert_allclose(got, expected, rtol=1e-10)


@pytest.mark.parametrize('components', [1, 3])
def test_prediction_shapes_and_valid_mixture(components: int) -> None:
    torch.manual_seed(components)
    predictor = RnnMdnPredictor(MdnLstm(ModelConfig(components=components)))
    assert isinstance(predictor, Predictor)
    observed = random_walk(np.random.default_rng(0), batch=5, length=11)
    prediction = predictor.predict(observed)
    assert prediction.mean_px.shape == (5, 12, components, 2)
    assert prediction.cov_px2.shape == (5, 12, components, 2, 2)
    assert prediction.weight.shape == (5, 12, components)
    np.testing.assert_allclose(prediction.weight.sum(-1), 1.0, rtol=1e-6)
    np.testing.assert_allclose(prediction.cov_px2, np.swapaxes(prediction.cov_px2, -1, -2))
    assert (np.linalg.eigvalsh(prediction.cov_px2) > 0).all()
    # Only the last `observed` points count: older history is ignored.
    shorter = predictor.predict(observed[:, -8:])
    np.testing.assert_allclose(shorter.mean_px, prediction.mean_px)


@pytest.mark.parametrize('components', [1, 3])
def test_scale_and_translation_invariance(components: int) -> None:
    torch.manual_seed(7)
    model = MdnLstm(ModelConfig(components=components))
    with torch.no_grad():  # make the head matter: the default init is deliberately small
        model.head[-1].weight.mul_(10.0)
    predictor = RnnMdnPredictor(model)
    observed = random_walk(np.random.default_rng(3), batch=6)
    base = predictor.predict(observed)
    origin = observed[:, -1:, None, :]

    scaled = predictor.predict(2.0 * observed)
    np.testing.assert_allclose(scaled.mean_px - 2.0 * origin, 2.0 * (base.mean_px - origin),
                               rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(scaled.cov_px2, 4.0 * base.cov_px2, rtol=1e-4)
    np.testing.assert_allclose(scaled.weight, base.weight, rtol=1e-5)

    shift = np.array([1234.5, -321.25])
    moved = predictor.predict(observed + shift)
    np.testing.assert_allclose(moved.mean_px, base.mean_px + shift, rtol=0, atol=1e-3)
    np.testing.assert_allclose(moved.cov_px2, base.cov_px2, rtol=1e-4)


def test_position_input_model_moves_with_the_image_centre() -> None:
    """With ``position_input`` the prediction depends on where the window is in the image,
    and shifting window and image centre together only shifts it."""
    torch.manual_seed(8)
    model = MdnLstm(ModelConfig(components=2, position_input=True))
    with torch.no_grad():
        model.head[-1].weight.mul_(10.0)
        model.embedding[0].weight[:, 4:].mul_(20.0)  # make the position features matter
    predictor = RnnMdnPredictor(model)
    observed = random_walk(np.random.default_rng(4), batch=5)
    frames = ImageFrames(np.full((5, 2), [640.0, 360.0]), np.full(5, 1280.0))
    base = predictor.predict(observed, frames)
    shift = np.array([-300.0, 125.0])
    moved = predictor.predict(observed + shift, ImageFrames(frames.centre_px + shift,
                                                              frames.width_px))
    np.testing.assert_allclose(moved.mean_px, base.mean_px + shift, rtol=0, atol=1e-3)
    np.testing.assert_allclose(moved.cov_px2, base.cov_px2, rtol=1e-4)
    elsewhere = predictor.predict(observed + shift, frames)
    assert np.abs(elsewhere.mean_px - shift - base.mean_px).max() > 0.1
    # A model without position input ignores the frames.
    plain = RnnMdnPredictor(MdnLstm(ModelConfig()))
    np.testing.assert_array_equal(plain.predict(observed, frames).mean_px,
                                  plain.predict(observed).mean_px)


def test_position_input_model_needs_matching_frames() -> None:
    predictor = RnnMdnPredictor(MdnLstm(ModelConfig(position_input=True)))
    observed = random_walk(np.random.default_rng(5), batch=3)
    with pytest.raises(UavPredictError, match='image position'):
        predictor.predict(observed)
    with pytest.raises(UavPredictError, match='2 image frames for 3 tracks'):
        predictor.predict(observed, ImageFrames.of_size(np.full((2, 2), 640.0)))


def test_image_frames_validate_and_clip() -> None:
    frames = ImageFrames.of_size(np.array([[640, 512], [1920, 1080]]))
    np.testing.assert_array_equal(frames.centre_px, [[320, 256], [960, 540]])
    np.testing.assert_array_equal(frames.width_px, [640, 1920])
    features = frames.position_features(np.array([[[0.0, 256.0], [2000.0, 256.0]],
                                                  [[960.0, 540.0], [1920.0, 0.0]]]))
    np.testing.assert_allclose(features, [[[-0.5, 0.0], [1.0, 0.0]],
                                          [[0.0, 0.0], [0.5, -0.28125]]])
    with pytest.raises(UavPredictError, match=r'track\(s\) \[1\].*image size is needed'):
        ImageFrames(np.array([[1.0, 1.0], [np.nan, 2.0]]), np.array([10.0, 10.0]))
    with pytest.raises(UavPredictError, match=r'track\(s\) \[0\]'):
        ImageFrames(np.zeros((1, 2)), np.zeros(1))
    with pytest.raises(UavPredictError, match=r'centre_px \[B, 2\]'):
        ImageFrames(np.zeros((2, 3)), np.ones(2))


def test_scale_is_median_step_with_floor() -> None:
    track = np.zeros((1, 8, 2))
    track[0, :, 0] = np.cumsum([0, 1, 1, 1, 50, 1, 2, 3])  # one 50 px jump among 1-3 px steps
    assert float(window_scale(torch.as_tensor(track), 0.5)[0]) == pytest.approx(1.0)
    hovering = np.full((1, 8, 2), 300.0)
    assert float(window_scale(torch.as_tensor(hovering), 0.5)[0]) == pytest.approx(0.5)
    prediction = RnnMdnPredictor(MdnLstm(ModelConfig())).predict(hovering)
    assert np.isfinite(prediction.mean_px).all() and np.isfinite(prediction.cov_px2).all()


@pytest.mark.parametrize('baseline', ['least_squares', 'last_two', 'kalman_cv'])
def test_cv_extrapolation_is_exact_on_constant_velocity(baseline: str) -> None:
    A = cv_extrapolation_matrix(8, 12, baseline)
    np.testing.assert_allclose(A.sum(axis=1), 1.0, atol=1e-9)
    t = np.arange(20)[:, None]
    track = np.array([3.0, -7.0]) + np.array([2.5, 0.75]) * t
    if baseline == 'kalman_cv':
        # The filter starts at rest, so it lags a moving target; compare with the filter.
        from uav_predict.predictors.kalman import KalmanConfig, KalmanCV

        rng = np.random.default_rng(0)
        tracks = rng.normal(0, 5, (4, 8, 2)).cumsum(axis=1) + 300
        expected = KalmanCV(KalmanConfig(horizon=12)).predict(tracks).point_px()
        np.testing.assert_allclose(np.einsum('nt,btd->bnd', A, tracks), expected, atol=1e-9)
    else:
        np.testing.assert_allclose(A @ track[:8], track[8:], atol=1e-9)


def test_residual_model_defaults_to_constant_velocity() -> None:
    # With a zero head the residual model predicts exactly the least-squares extrapolation.
    model = constant_head(ModelConfig(baseline='least_squares', components=1),
                          np.zeros((12, 1, 6)))
    t = np.arange(20)[:, None]
    track = (np.array([100.0, 50.0]) + np.array([4.0, -3.0]) * t)[None]
    prediction = RnnMdnPredictor(model).predict(track[:, :8])
    np.testing.assert_allclose(prediction.point_px()[0], track[0, 8:], atol=1e-3)


def test_predictor_rejects_bad_input() -> None:
    predictor = RnnMdnPredictor(MdnLstm(ModelConfig()))
    with pytest.raises(UavPredictError, match='at least 8'):
        predictor.predict(np.zeros((2, 5, 2)))
    with pytest.raises(UavPredictError, match=r'\[B, T, 2\]'):
        predictor.predict(np.zeros((8, 2)))
    bad = random_walk(np.random.default_rng(0), batch=3)
    bad[1, 4, 0] = np.nan
    with pytest.raises(UavPredictError, match=r'non-finite.*\[1\]'):
        predictor.predict(bad)


@pytest.mark.parametrize(('field', 'value'), [('components', 0), ('observed', 2),
                                               ('baseline', 'kalman'), ('min_sigma', 0.0),
                                               ('scale_floor_px', float('nan')),
                                               ('position_input', 'yes'),
                                               ('presence_input', 1)])
def test_model_config_validation_names_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field):
        ModelConfig(**{field: value})
