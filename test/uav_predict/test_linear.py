"""Linear-extrapolation and last-point baselines: means and covariances in closed form."""

from __future__ import annotations

import numpy as np
import pytest

from uav_common.errors import ConfigError
from uav_predict.errors import UavPredictError
from uav_predict.predictors.last_point import LastPoint
from uav_predict.predictors.linear import LinearConfig, LinearLastTwo, LinearLeastSquares


def line(count: int, start: tuple[float, float], velocity: tuple[float, float]) -> np.ndarray:
    t = np.arange(count, dtype=float)[:, None]
    return np.asarray(start) + t * np.asarray(velocity)  # [count, 2] px


@pytest.mark.parametrize('predictor', [LinearLeastSquares(), LinearLastTwo()])
def test_exact_lines_are_continued_with_the_floor_covariance(predictor) -> None:
    track = line(20, (100.0, 40.0), (3.0, -1.5))
    pred = predictor.predict(track[None, :8])
    np.testing.assert_allclose(pred.point_px()[0], track[8:], atol=1e-9)
    cov = pred.cov_px2[0, :, 0]
    n = np.arange(1, 13)
    if predictor.name == 'linear':
        t_future = 7 + n - 3.5
        inflation = 1 + 1 / 8 + t_future ** 2 / np.sum((np.arange(8) - 3.5) ** 2)
    else:
        inflation = (1 + n) ** 2 + n ** 2
    np.testing.assert_allclose(cov[:, 0, 0], 1.5 ** 2 * inflation)
    np.testing.assert_allclose(cov[:, 1, 1], 1.5 ** 2 * inflation)
    np.testing.assert_allclose(cov[:, 0, 1], 0.0)


def test_least_squares_matches_polyfit_and_its_prediction_variance() -> None:
    rng = np.random.default_rng(5)
    tracks = line(8, (0.0, 0.0), (2.0, 1.0))[None] + rng.normal(scale=4.0, size=(30, 8, 2))
    pred = LinearLeastSquares().predict(tracks)
    t = np.arange(8.0)
    for b in range(30):
        for axis in range(2):
            coef, residuals, *_ = np.polyfit(t, tracks[b, :, axis], 1, full=True)
            future_t = 7.0 + np.arange(1, 13)
            np.testing.assert_allclose(pred.mean_px[b, :, 0, axis], np.polyval(coef, future_t))
            s2 = max(residuals[0] / 6, 1.5 ** 2)
            # the textbook OLS prediction variance s^2 (1 + x0' (X'X)^-1 x0)
            X = np.stack([np.ones(8), t], axis=1)
            x0 = np.stack([np.ones(12), future_t], axis=1)
            expected = s2 * (1 + np.einsum('ni,ij,nj->n', x0, np.linalg.inv(X.T @ X), x0))
            np.testing.assert_allclose(pred.cov_px2[b, :, 0, axis, axis], expected)


def test_last_two_noise_estimate_is_unbiased_for_iid_noise() -> None:
    rng = np.random.default_rng(2)
    sigma = 5.0
    tracks = line(8, (50.0, 50.0), (1.0, 2.0))[None] + rng.normal(scale=sigma,
                                                                   size=(20000, 8, 2))
    pred = LinearLastTwo().predict(tracks)
    # variance at step 1 is s^2 (4 + 1); its mean over tracks estimates sigma^2 * 5
    assert np.mean(pred.cov_px2[:, 0, 0, 0, 0]) == pytest.approx(5 * sigma ** 2, rel=0.03)
    np.testing.assert_allclose(pred.point_px()[0, 0], 2 * tracks[0, -1] - tracks[0, -2])


def test_last_point_stands_still_with_quadratically_growing_variance() -> None:
    track = line(8, (10.0, 20.0), (3.0, 4.0))
    pred = LastPoint().predict(track[None])
    np.testing.assert_allclose(pred.point_px()[0], np.tile(track[-1], (12, 1)))
    n = np.arange(1, 13)
    np.testing.assert_allclose(pred.cov_px2[0, :, 0, 0, 0], 9.0 * n ** 2)
    np.testing.assert_allclose(pred.cov_px2[0, :, 0, 1, 1], 16.0 * n ** 2)
    hover = LastPoint().predict(np.full((1, 1, 2), 7.0))  # one point: the floor
    np.testing.assert_allclose(hover.cov_px2[0, :, 0, 0, 0], 1.5 ** 2 * n ** 2)


@pytest.mark.parametrize('predictor', [LinearLeastSquares(), LinearLastTwo(), LastPoint()])
def test_bad_input_is_named(predictor) -> None:
    with pytest.raises(UavPredictError, match='no detection'):
        predictor.predict(np.full((1, 8, 2), np.nan))
    with pytest.raises(UavPredictError, match='inf'):
        predictor.predict(np.full((1, 8, 2), np.inf))
    with pytest.raises(UavPredictError, match=r'\[B, T, 2\]'):
        predictor.predict(np.zeros((8, 2)))
    if predictor.min_observations > 1:
        with pytest.raises(UavPredictError, match='at least 2'):
            predictor.predict(np.zeros((1, 1, 2)))


def test_invalid_config() -> None:
    with pytest.raises(ConfigError, match='min_sigma_px'):
        LinearConfig(min_sigma_px=0.0)
    with pytest.raises(ConfigError, match='horizon'):
        LinearConfig(horizon=0)
