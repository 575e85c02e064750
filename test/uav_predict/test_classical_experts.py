"""The classical experts of self-scoring: the bank beside the fallback filter, the windows'
contexts, the merged Gaussian and the shares learned per camera and context."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from uav_predict.data.windows import cut_windows
from uav_predict.errors import UavPredictError
from uav_predict.predictors.base import Prediction
from uav_predict.predictors.kalman import KalmanConfig, KalmanCV
from uav_predict.self_scoring.classical import merged_gaussian, row_nanmedian, window_contexts
from uav_predict.self_scoring.config import SelfScoringConfig
from uav_predict.self_scoring.offline import self_scored_forecasts
from uav_predict.self_scoring.online import SelfScoring

HORIZON = 12
EDGES = SelfScoringConfig().context_edges


class _Wrong:
    """A learned model that is always 3 px/step off along u (so the classical side decides)."""

    name, min_observations, horizon, reads_gaps = 'wrong', 8, HORIZON, True

    def __init__(self) -> None:
        self.kalman = KalmanCV(KalmanConfig(horizon=HORIZON))

    def predict(self, observed_px, frames=None):
        base = self.kalman.predict(observed_px)
        steps = np.arange(1, HORIZON + 1)[None, :, None, None]
        return Prediction(base.mean_px + 3.0 * steps * np.array([1.0, 0.0]), base.cov_px2,
                          base.weight)


def _line(frames: int, velocity: tuple[float, float], noise_px: float,
          rng: np.random.Generator) -> np.ndarray:
    t = np.arange(frames, dtype=float)[:, None]
    return (rng.uniform(100, 500, 2) + t * np.array(velocity)
            + noise_px * rng.standard_normal((frames, 2)))


def test_contexts_read_how_irregular_the_observed_motion_is() -> None:
    rng = np.random.default_rng(0)
    smooth = _line(8, (3.0, 1.0), 0.0, rng)
    glitch = smooth.copy()
    glitch[4] += 40.0  # one label 40 px off
    batch = np.stack([smooth, glitch, smooth + 1000.0, 10.0 * glitch])
    context = window_contexts(batch, EDGES)
    assert context[0] == 0 and context[1] == len(EDGES)  # a line; a glitch
    assert context[2] == context[0] and context[3] == context[1]  # moved, or ten times larger
    missed = glitch.copy()
    missed[6] = np.nan  # a missed frame: the glitch is still read, nothing is NaN
    gappy = np.stack([missed, np.full((8, 2), np.nan)])
    assert window_contexts(gappy, EDGES).tolist() == [len(EDGES), 0]
    # a glitch between two missed frames is still a glitch, and a line with holes a line
    longer = _line(16, (3.0, 1.0), 0.0, rng)  # (as the tracker's history)
    around = longer.copy()
    around[8] += 40.0
    around[[7, 9]] = np.nan  # no three detections in a row around it
    holes = longer.copy()
    holes[[1, 2, 5, 12]] = np.nan
    assert window_contexts(np.stack([around, holes]), EDGES).tolist() == [len(EDGES), 0]
    assert window_contexts(batch, ()).tolist() == [0, 0, 0, 0]  # one context


@settings(max_examples=300, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 6), st.integers(0, 12)),
              elements=st.one_of(st.just(np.nan), st.floats(0.0, 1e6))))
def test_the_row_median_is_numpys_nan_median_to_the_bit(values: np.ndarray) -> None:
    with warnings.catch_warnings():  # all-NaN rows
        warnings.simplefilter('ignore', RuntimeWarning)
        expected = np.nanmedian(values, axis=1) if values.shape[1] else np.full(len(values),
                                                                               np.nan)
    assert np.array_equal(row_nanmedian(values), expected, equal_nan=True)


@settings(max_examples=60, deadline=None)
@given(arrays(float, (3, 4, 5, 2), elements=st.floats(-500, 500)),
       arrays(float, (3, 4, 5, 2), elements=st.floats(0.1, 30)),
       arrays(float, (3, 5), elements=st.floats(0.01, 1)))
def test_the_merged_gaussian_keeps_the_mixtures_mean_and_covariance(
        mean: np.ndarray, sigma: np.ndarray, raw_shares: np.ndarray) -> None:
    cov = np.zeros((*sigma.shape, 2))
    cov[..., 0, 0], cov[..., 1, 1] = sigma[..., 0] ** 2, sigma[..., 1] ** 2
    experts = Prediction(mean, cov, np.full(mean.shape[:3], 0.2))
    shares = raw_shares / raw_shares.sum(axis=1, keepdims=True)
    merged = merged_gaussian(experts, shares)
    mixture = Prediction(mean, cov, np.broadcast_to(shares[:, None, :], mean.shape[:3]).copy())
    assert merged.components == 1
    np.testing.assert_allclose(merged.point_px(), mixture.point_px(), atol=1e-9)
    np.testing.assert_allclose(merged.cov_px2[:, :, 0], mixture.moment_matched_cov_px2(),
                               rtol=1e-9, atol=1e-7)


def _replay(tracks: list[np.ndarray], config: SelfScoringConfig
            ) -> tuple[SelfScoring, Prediction, np.ndarray]:
    scoring = SelfScoring(HORIZON, config)
    windows = cut_windows(tracks)
    kalman = KalmanCV(KalmanConfig(horizon=HORIZON))
    made = self_scored_forecasts(tracks, windows, _Wrong(), kalman, config=config,
                                 scoring=scoring)
    return scoring, made.prediction, windows.future_px


def _fde(prediction: Prediction, future_px: np.ndarray) -> float:
    return float(np.linalg.norm(prediction.point_px()[:, -1] - future_px[:, -1], axis=-1).mean())


def test_the_classical_share_goes_per_context_to_the_expert_that_is_right() -> None:
    rng = np.random.default_rng(1)
    # hovering targets with 1 px label noise (irregular windows: the last point is right)
    # and fast straight ones with exact labels (smooth windows: a line is right), one camera
    hovering = [_line(120, (0.0, 0.0), 1.0, rng) for _ in range(6)]
    straight = [_line(120, (6.0, -2.0), 0.0, rng) for _ in range(6)]
    tracks = [t for pair in zip(hovering, straight, strict=True) for t in pair]
    names = SelfScoringConfig().classical
    scoring, made, future = _replay(tracks, SelfScoringConfig())
    hover_context = int(np.bincount(window_contexts(np.stack([t[:8] for t in hovering]),
                                                    EDGES)).argmax())
    assert hover_context != 0 and window_contexts(straight[0][None, :8], EDGES)[0] == 0
    shares = scoring.classical.shares(np.array([0, hover_context]))  # camera 0
    last_point = 1 + names.index('last_point')
    assert shares[1].argmax() == last_point and shares[1, last_point] > 0.5  # hovering: hold
    assert shares[0, last_point] < 0.05  # straight: never
    # pooled into one context, one winner serves both kinds of track worse
    _, pooled, _ = _replay(tracks, SelfScoringConfig(context_edges=()))
    _, alone, _ = _replay(tracks, SelfScoringConfig.filter_alone())
    assert _fde(made, future) < min(_fde(pooled, future), _fde(alone, future))
    scores = scoring.camera_scores()[0]
    assert scores.fde_px['classical'] < scores.fde_px['filter']


def test_the_fallback_filters_own_score_does_not_depend_on_the_bank() -> None:
    rng = np.random.default_rng(2)
    tracks = [_line(80, (2.0, 1.0), 1.0, rng) for _ in range(4)]
    config = dict(camera_half_life=1e12)
    with_bank = _replay(tracks, SelfScoringConfig(**config))[0].camera_scores()[0]
    alone = _replay(tracks, SelfScoringConfig.filter_alone(**config))[0].camera_scores()[0]
    assert with_bank.fde_px['filter'] == pytest.approx(alone.fde_px['filter'], rel=1e-12)
    assert 'classical' not in alone.fde_px


def test_an_unknown_classical_expert_is_refused() -> None:
    with pytest.raises(UavPredictError, match=r'unknown classical expert.*nope'):
        SelfScoring(HORIZON, SelfScoringConfig(classical=('linear', 'nope')))


def test_classical_forecasts_for_a_pool_of_one_are_refused() -> None:
    scoring = SelfScoring(HORIZON, SelfScoringConfig(classical=()))
    kalman = KalmanCV(KalmanConfig(horizon=HORIZON)).predict(np.zeros((1, 8, 2)))
    two = Prediction(*(np.concatenate([a, a], axis=2) for a in (kalman.mean_px, kalman.cov_px2)),
                     np.full((1, HORIZON, 2), 0.5))
    with pytest.raises(UavPredictError, match='2 classical forecasts'):
        scoring.combine([1], ['cam'], [7], kalman, two)


def test_the_filters_forecast_alone_stands_for_every_classical_expert() -> None:
    kalman = KalmanCV(KalmanConfig(horizon=HORIZON)).predict(np.zeros((1, 8, 2)))
    with_bank, alone = SelfScoring(HORIZON), SelfScoring(HORIZON, SelfScoringConfig.filter_alone())
    made = with_bank.combine([1], ['cam'], [7], kalman, kalman)
    np.testing.assert_allclose(made.mean_px, alone.combine([1], ['cam'], [7], kalman,
                                                           kalman).mean_px)
    assert made.components == 2


def test_an_expert_that_fails_or_overflows_forecasts_as_the_filter() -> None:
    pool = SelfScoring(HORIZON, SelfScoringConfig()).classical
    batch = np.zeros((2, 8, 2))
    batch[1, ::2] = 1e200  # squared steps overflow the last point's and the line's spread
    filtered = KalmanCV(KalmanConfig(horizon=HORIZON)).predict(np.zeros((2, 8, 2)))
    made, context = pool.forecasts(batch, filtered)
    assert made.is_finite() and made.components == pool.experts
    for name in ('last_point', 'linear'):  # broken on row 1: the filter's there, not on row 0
        j = pool.names.index(name)
        np.testing.assert_array_equal(made.mean_px[1, :, j], filtered.mean_px[1, :, 0])
        np.testing.assert_array_equal(made.cov_px2[1, :, j], filtered.cov_px2[1, :, 0])
        assert not np.array_equal(made.cov_px2[0, :, j], filtered.cov_px2[0, :, 0])
    assert context.shape == (2,)
