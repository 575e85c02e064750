"""The vectorised constant-velocity Kalman filter: equal to filterpy, calibrated, on target."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from uav_common.errors import ConfigError
from uav_predict.data.annotations import read_annotations
from uav_predict.data.windows import cut_windows
from uav_predict.errors import UavPredictError
from uav_predict.metrics import D2_1SIGMA, D2_2SIGMA, mahalanobis_sq, score_predictions
from uav_predict.predictors.kalman import KalmanConfig, KalmanCV, cv_model


def filterpy_reference(track_px: np.ndarray, config: KalmanConfig
                       ) -> tuple[np.ndarray, np.ndarray]:
    """One filterpy filter over a ``[T, 2]`` track: predicted means and covariances."""
    F, Q, H, R = cv_model(config)
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.F, kf.Q, kf.H, kf.R = F, Q, H, R
    kf.x = np.array([track_px[0, 0], 0.0, track_px[0, 1], 0.0])
    kf.P = np.diag([R[0, 0], config.initial_velocity_var, R[1, 1], config.initial_velocity_var])
    for z in track_px[1:]:
        kf.predict()
        kf.update(z)
    means, covs = [], []
    for _ in range(config.horizon):
        kf.predict()
        means.append(H @ kf.x)
        covs.append(H @ kf.P @ H.T + (R if config.include_observation_noise else 0.0))
    return np.array(means), np.array(covs)


@pytest.mark.parametrize('with_r', [True, False])
def test_equals_a_loop_of_filterpy_filters(with_r: bool) -> None:
    rng = np.random.default_rng(1)
    tracks = np.cumsum(rng.normal(scale=3.0, size=(25, 8, 2)), axis=1) + 300.0
    config = KalmanConfig(include_observation_noise=with_r)
    pred = KalmanCV(config).predict(tracks)
    for b in range(len(tracks)):
        mean, cov = filterpy_reference(tracks[b], config)
        np.testing.assert_allclose(pred.mean_px[b, :, 0], mean, rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(pred.cov_px2[b, :, 0], cov, rtol=1e-10, atol=1e-9)


def test_single_observation_predicts_standing_still_with_growing_covariance() -> None:
    pred = KalmanCV().predict(np.array([[[10.0, 20.0]]]))
    np.testing.assert_allclose(pred.point_px()[0], np.tile([10.0, 20.0], (12, 1)))
    variance = pred.cov_px2[0, :, 0, 0, 0]
    assert np.all(np.diff(variance) > 0)


def test_noise_free_constant_velocity_is_extrapolated() -> None:
    t = np.arange(20.0)
    track = np.stack([100 + 4.0 * t, 50 - 2.5 * t], axis=1)
    pred = KalmanCV().predict(track[None, :8])
    # 8 noise-free points pin the velocity down to a fraction of a pixel per frame
    errors = np.linalg.norm(pred.point_px()[0] - track[8:], axis=1)
    assert errors[-1] < 1.0


def sample_model_tracks(config: KalmanConfig, count: int, length: int,
                        rng: np.random.Generator) -> np.ndarray:
    """``[count, length, 2]`` noisy observations drawn from exactly the filter's model."""
    F, Q, H, _ = cv_model(config)
    x = np.zeros((count, 4))
    x[:, [1, 3]] = rng.normal(scale=np.sqrt(config.initial_velocity_var), size=(count, 2))
    obs = np.empty((count, length, 2))
    chol_q = np.linalg.cholesky(Q + 1e-12 * np.eye(4))
    for t in range(length):
        if t:
            x = x @ F.T + rng.normal(size=(count, 4)) @ chol_q.T
        obs[:, t] = x @ H.T + rng.normal(scale=config.sigma_obs_px, size=(count, 2))
    return obs


def test_observation_covariance_is_calibrated_and_state_covariance_is_not() -> None:
    """H P H' + R covers the next noisy observation at the nominal rate; H P H' under-covers.

    The tracks are drawn from the filter's own model (velocity from the prior, white-noise
    acceleration, observation noise), so the filter's predictive distribution is exact.
    """
    rng = np.random.default_rng(7)
    config = KalmanConfig()
    tracks = sample_model_tracks(config, 20000, 20, rng)
    observed, future = tracks[:, :8], tracks[:, 8:]
    for with_r, step in ((True, 1), (True, 12), (False, 1)):
        pred = KalmanCV(KalmanConfig(include_observation_noise=with_r)).predict(observed)
        d2 = mahalanobis_sq(pred.point_px()[:, step - 1],
                            pred.moment_matched_cov_px2()[:, step - 1], future[:, step - 1])
        cover1, cover2 = np.mean(d2 <= D2_1SIGMA), np.mean(d2 <= D2_2SIGMA)
        if with_r:
            # binomial standard error at n = 20000 is 0.0033 (1 sigma) and 0.0015 (2 sigma)
            assert cover1 == pytest.approx(0.6827, abs=0.015), step
            assert cover2 == pytest.approx(0.9545, abs=0.008), step
        else:
            assert cover1 < 0.6827 - 0.05


@pytest.mark.parametrize('field', ['sigma_obs_px', 'accel_var', 'initial_velocity_var'])
def test_invalid_noise_parameters_are_named(field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        KalmanConfig(**{field: -1.0})
    with pytest.raises(ConfigError, match=field):
        KalmanConfig(**{field: float('nan')})


@pytest.mark.data
def test_reference_figures_on_anti_uav410_val(shared_data: Path) -> None:
    """FDE at 8/10/12 frames within 2 % of the reference measurement on val."""
    windows = cut_windows(read_annotations(shared_data / 'anti_uav410' / 'val'))
    assert (len(windows), int(windows.clean.sum())) == (18095, 13848)
    kalman = KalmanCV()
    rows = score_predictions(kalman.name, kalman.predict(windows.observed_px),
                             windows.future_px, windows.clean)
    fde = {(r.subset, r.horizon): r.fde_mean for r in rows}
    reference = {('all', 8): 34.1, ('all', 10): 43.5, ('all', 12): 53.0,
                 ('clean', 8): 13.0, ('clean', 10): 17.0, ('clean', 12): 21.0}
    for key, value in reference.items():
        assert fde[key] == pytest.approx(value, rel=0.02), key


def test_a_forecast_that_overflows_is_an_error_not_an_inf() -> None:
    kf = KalmanCV()
    observed = np.array([[[1.0, 1.0], [2.0, 2.0]], [[1e308, 1.0], [-1e308, 1.0]]])
    with pytest.raises(UavPredictError, match=r'kalman_cv: forecast of track\(s\) \[1\]'):
        kf.predict(observed)
    bound = np.array([[[1e5, -1e5], [-1e5, 1e5]] * 4])  # [1, 8, 2]: the worst the tracker lets in
    assert np.isfinite(kf.predict(bound).mean_px).all()


def test_predict_equals_filtering_step_by_step() -> None:
    """predict() is the filter as one linear map; it equals filter() + forecast()."""
    rng = np.random.default_rng(11)
    kf = KalmanCV()
    for T in (1, 2, 5, 8, 20):
        observed = rng.uniform(-1e4, 1e4, (7, T, 2))
        fast = kf.predict(observed)
        slow = kf.forecast(*kf.filter(observed))
        np.testing.assert_allclose(fast.mean_px, slow.mean_px, rtol=1e-9, atol=1e-6)
        np.testing.assert_allclose(fast.cov_px2, slow.cov_px2, rtol=1e-12)
        np.testing.assert_array_equal(fast.weight, slow.weight)
