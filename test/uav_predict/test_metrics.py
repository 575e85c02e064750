"""Metrics against closed-form values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2, multivariate_normal

from uav_predict.errors import EvaluationError
from uav_predict.metrics import (
    D2_1SIGMA,
    D2_2SIGMA,
    METRIC_COLUMNS,
    mixture_log_prob,
    rows_to_csv,
    score_predictions,
)
from uav_predict.predictors.base import Prediction


def isotropic(mean_px: np.ndarray, sigma_px: float) -> Prediction:
    """``[W, N, 2]`` means with ``sigma^2 I`` covariances."""
    cov = np.broadcast_to(np.eye(2) * sigma_px ** 2, (*mean_px.shape[:2], 2, 2)).copy()
    return Prediction.gaussian(mean_px, cov)


def test_coverage_radii_are_the_chi2_quantiles() -> None:
    # the chi-square CDF with 2 degrees of freedom is 1 - exp(-d2 / 2)
    assert 1 - math.exp(-D2_1SIGMA / 2) == pytest.approx(0.6827)
    assert 1 - math.exp(-D2_2SIGMA / 2) == pytest.approx(0.9545)
    assert abs(D2_1SIGMA - 2.2958) < 1e-4
    assert abs(D2_2SIGMA - 6.1801) < 1e-4


def test_fde_ade_nll_and_coverage_closed_form() -> None:
    sigma = 2.0
    future = np.zeros((2, 12, 2))
    mean = np.zeros((2, 12, 2))
    mean[0, :, 0] = np.arange(1, 13)  # window 0: error n px at step n
    mean[1, :, 1] = 3.0  # window 1: error 3 px everywhere
    rows = score_predictions('m', isotropic(mean, sigma), future, np.array([True, False]),
                             horizons=(8, 12))
    by = {(r.subset, r.horizon): r for r in rows}
    assert set(by) == {('all', 8), ('all', 12), ('clean', 8), ('clean', 12)}
    r = by['all', 8]
    assert r.fde_mean == pytest.approx((8 + 3) / 2)
    assert r.fde_std == pytest.approx(2.5)  # population std of {8, 3}
    assert r.fde_median == pytest.approx(5.5)
    assert r.ade_mean == pytest.approx((np.mean(np.arange(1, 9)) + 3) / 2)
    nll = [math.log(2 * math.pi * sigma ** 2) + e ** 2 / (2 * sigma ** 2) for e in (8, 3)]
    assert r.nll_mean == pytest.approx(np.mean(nll))
    # d2 = e^2 / sigma^2: 16 and 2.25 -> only window 1 inside the 1-sigma ellipse (2.2958)
    assert (r.coverage_1sigma, r.coverage_2sigma) == (0.5, 0.5)
    assert r.windows == 2
    c = by['clean', 12]
    assert (c.fde_mean, c.windows, c.ade_mean) == (pytest.approx(12), 1, pytest.approx(6.5))


def test_mixture_log_prob_matches_scipy_and_is_stable() -> None:
    rng = np.random.default_rng(0)
    K = 3
    mean = rng.normal(size=(5, K, 2)) * 10
    a = rng.normal(size=(5, K, 2, 2))
    cov = a @ np.swapaxes(a, -1, -2) + np.eye(2)
    weight = rng.dirichlet(np.ones(K), size=5)
    x = rng.normal(size=(5, 2)) * 10
    expected = [math.log(sum(weight[b, k] * multivariate_normal(mean[b, k], cov[b, k]).pdf(x[b])
                             for k in range(K))) for b in range(5)]
    assert mixture_log_prob(mean, cov, weight, x) == pytest.approx(expected, rel=1e-10)
    # a point 1e4 sigma away: every density underflows, the log-sum-exp does not
    far = mixture_log_prob(np.zeros((1, 2, 2)), np.broadcast_to(np.eye(2), (1, 2, 2, 2)),
                           np.array([[0.5, 0.5]]), np.array([[1e4, 0.0]]))
    assert far[0] == pytest.approx(-math.log(2 * math.pi) - 0.5e8)
    # a zero-weight component changes nothing
    one = mixture_log_prob(mean[:, :1], cov[:, :1], np.ones((5, 1)), x)
    padded = mixture_log_prob(mean[:, :2], cov[:, :2], np.stack([np.ones(5), np.zeros(5)], 1), x)
    assert padded == pytest.approx(one)


def test_coverage_uses_the_moment_matched_gaussian() -> None:
    # two unit components at u = -1 and +1: total covariance diag(2, 1), mean 0
    mean = np.zeros((1, 1, 2, 2))
    mean[0, 0, :, 0] = (-1.0, 1.0)
    cov = np.broadcast_to(np.eye(2), (1, 1, 2, 2, 2)).copy()
    pred = Prediction(mean, cov, np.full((1, 1, 2), 0.5))
    inside = np.array([[[math.sqrt(2 * 2.29), 0.0]]])  # d2 = 2.29 < 2.2958
    outside = np.array([[[math.sqrt(2 * 2.30), 0.0]]])
    assert score_predictions('m', pred, inside, np.array([True]), (1,))[0].coverage_1sigma == 1
    assert score_predictions('m', pred, outside, np.array([True]), (1,))[0].coverage_1sigma == 0


def test_empty_clean_subset_gives_no_rows_and_zero_windows_is_an_error() -> None:
    pred = isotropic(np.zeros((3, 12, 2)), 1.0)
    rows = score_predictions('m', pred, np.zeros((3, 12, 2)), np.zeros(3, bool))
    assert {r.subset for r in rows} == {'all'}
    with pytest.raises(EvaluationError, match='zero windows'):
        score_predictions('m', isotropic(np.zeros((0, 12, 2)), 1.0), np.zeros((0, 12, 2)),
                          np.zeros(0, bool))


@pytest.mark.parametrize(('break_it', 'words'), [
    (lambda m, c: (m.__setitem__((0, 0, 0, 0), np.nan), c), 'non-finite mean'),
    (lambda m, c: (m, c.__setitem__((1, 3, 0), np.diag([1.0, -1.0])) or c), 'positive'),
])
def test_bad_predictions_are_named(break_it, words: str) -> None:
    mean = np.zeros((2, 12, 1, 2))
    cov = np.broadcast_to(np.eye(2), (2, 12, 1, 2, 2)).copy()
    break_it(mean, cov)
    pred = Prediction(mean, cov, np.ones((2, 12, 1)))
    with pytest.raises(EvaluationError, match=words) as info:
        score_predictions('my_model', pred, np.zeros((2, 12, 2)), np.ones(2, bool))
    assert 'my_model' in str(info.value)


@pytest.mark.parametrize(('weights', 'words'), [
    ((1.0 + 2e-16, -2e-16), 'negative mixture weights'),  # else: NLL nan, outside every HDR
    ((0.5, 0.4), 'sum to 1'),
])
def test_bad_mixture_weights_are_named(weights: tuple[float, float], words: str) -> None:
    mean = np.zeros((2, 12, 2, 2))
    cov = np.broadcast_to(np.eye(2), (2, 12, 2, 2, 2)).copy()
    weight = np.broadcast_to(np.array(weights), (2, 12, 2)).copy()
    with pytest.raises(EvaluationError, match=words) as info:
        score_predictions('my_model', Prediction(mean, cov, weight), np.zeros((2, 12, 2)),
                          np.ones(2, bool))
    assert 'my_model' in str(info.value)


def test_short_predictions_and_mismatched_truth_are_errors() -> None:
    with pytest.raises(EvaluationError, match='horizon 12'):
        score_predictions('m', isotropic(np.zeros((2, 10, 2)), 1.0), np.zeros((2, 12, 2)),
                          np.ones(2, bool))
    with pytest.raises(EvaluationError, match='future_px'):
        score_predictions('m', isotropic(np.zeros((2, 12, 2)), 1.0), np.zeros((3, 12, 2)),
                          np.ones(2, bool))


def test_csv_has_the_exact_header() -> None:
    assert ','.join(METRIC_COLUMNS) == ('model,subset,horizon,fde_mean,fde_std,fde_median,'
                                        'ade_mean,nll_mean,coverage_1sigma,coverage_2sigma,'
                                        'hdr_coverage_1sigma,hdr_coverage_2sigma,windows,model_share')
    rows = score_predictions('m', isotropic(np.ones((2, 12, 2)), 1.0), np.zeros((2, 12, 2)),
                             np.ones(2, bool))
    lines = rows_to_csv(rows).splitlines()
    assert lines[0] == ','.join(METRIC_COLUMNS)
    assert lines[1].split(',')[:3] == ['m', 'all', '8']
    assert float(lines[1].split(',')[3]) == pytest.approx(math.sqrt(2))
    assert len(lines) == 1 + 6


def test_hdr_coverage_equals_the_ellipse_test_for_one_gaussian() -> None:
    rng = np.random.default_rng(3)
    mean = rng.normal(0, 5, (500, 12, 2))
    cov = np.tile(np.array([[4.0, 1.0], [1.0, 2.0]]), (500, 12, 1, 1))
    truth = mean + rng.normal(0, 2, mean.shape)
    pred = Prediction(mean[:, :, None], cov[:, :, None], np.ones((500, 12, 1)))
    for row in score_predictions('m', pred, truth, np.ones(500, bool)):
        assert (row.hdr_coverage_1sigma, row.hdr_coverage_2sigma) == (
            row.coverage_1sigma, row.coverage_2sigma)


def test_hdr_coverage_is_nominal_for_points_drawn_from_a_heavy_tailed_mixture() -> None:
    """Truth drawn from the predicted mixture itself: the HDR covers the nominal mass, while the
    moment-matched ellipse of a narrow core plus a wide low-weight component does not (it holds
    the whole core at 1 sigma, 0.91, and too little of the tail at 2 sigma, 0.93)."""
    rng = np.random.default_rng(4)
    W = 6000
    mean = np.zeros((W, 12, 2, 2))
    cov = np.empty((W, 12, 2, 2, 2))
    cov[:, :, 0] = np.eye(2)
    cov[:, :, 1] = 400.0 * np.eye(2)
    weight = np.tile([0.9, 0.1], (W, 12, 1))
    wide = rng.random((W, 12)) < 0.1
    truth = rng.standard_normal((W, 12, 2)) * np.where(wide, 20.0, 1.0)[..., None]
    rows = score_predictions('m', Prediction(mean, cov, weight), truth, np.ones(W, bool))
    for row in rows:
        assert row.hdr_coverage_1sigma == pytest.approx(0.6827, abs=0.02)
        assert row.hdr_coverage_2sigma == pytest.approx(0.9545, abs=0.01)
        assert row.coverage_1sigma == pytest.approx(0.911, abs=0.02)
        assert row.coverage_2sigma == pytest.approx(0.927, abs=0.01)
    again = score_predictions('m', Prediction(mean, cov, weight), truth, np.ones(W, bool))
    assert [r.hdr_coverage_2sigma for r in again] == [r.hdr_coverage_2sigma for r in rows]


def test_calibration_curve_is_the_diagonal_for_a_calibrated_mixture_and_changes_nothing() -> None:
    """Truth drawn from the predicted mixture: every level's HDR holds its nominal share.
    Asking for the curve leaves the metric rows exactly as they are without it."""
    from uav_predict.metrics import CALIBRATION_COLUMNS, CALIBRATION_LEVELS

    rng = np.random.default_rng(5)
    W = 5000
    mean = np.zeros((W, 12, 2, 2))
    mean[:, :, 1] = [3.0, 0.0]
    cov = np.empty((W, 12, 2, 2, 2))
    cov[:, :, 0] = np.eye(2)
    cov[:, :, 1] = 25.0 * np.eye(2)
    weight = np.tile([0.7, 0.3], (W, 12, 1))
    wide = rng.random((W, 12)) < 0.3
    truth = np.where(wide[..., None], mean[:, :, 1] + 5.0 * rng.standard_normal((W, 12, 2)),
                     rng.standard_normal((W, 12, 2)))
    clean = rng.random(W) < 0.5
    prediction = Prediction(mean, cov, weight)
    curve = []
    rows = score_predictions('m', prediction, truth, clean, calibration=curve)
    assert rows == score_predictions('m', prediction, truth, clean)
    assert len(curve) == 2 * 3 * len(CALIBRATION_LEVELS)
    for row in curve:
        assert row.coverage == pytest.approx(row.level, abs=0.03), row
        assert row.windows == (W if row.subset == 'all' else int(clean.sum()))
    # An over-confident Gaussian (sigma half the truth's) lies below the diagonal everywhere.
    narrow = []
    score_predictions('g', isotropic(np.zeros((W, 12, 2)), 0.5),
                      rng.standard_normal((W, 12, 2)), clean, calibration=narrow)
    assert all(r.coverage < r.level - 0.05 for r in narrow if 0.1 < r.level < 0.99)
    assert rows_to_csv(curve, CALIBRATION_COLUMNS).splitlines()[0] == ','.join(CALIBRATION_COLUMNS)


def random_mixtures(rng: np.random.Generator, windows: int, *, spread: float, scale: float,
                    truth_sd: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Three-component mixtures with random means (sd ``spread``), sizes (0.5-``scale`` times
    a fixed shape) and weights, and true points with sd ``truth_sd``: one step per window."""
    mean = rng.normal(0.0, spread, (windows, 3, 2))
    cov = np.broadcast_to(np.diag([1.0, 2.0]), (windows, 3, 2, 2)) * rng.uniform(
        0.5, scale, (windows, 3, 1, 1))
    weight = rng.dirichlet(np.ones(3), windows)
    return mean, cov, weight, rng.normal(0.0, truth_sd, (windows, 2))


def test_keyed_hdr_samples_make_each_window_independent_of_order_and_subset() -> None:
    """With window keys a window's HDR verdicts are the same in any order and any subset (the
    live evaluator scores a subset in stamp order); one stream in window order is not."""
    from uav_predict.data.windows import Windows
    from uav_predict.metrics import CALIBRATION_LEVELS, hdr_inside

    rng = np.random.default_rng(6)
    W = 3000
    mean, cov, weight, truth = random_mixtures(rng, W, spread=1.0, scale=4.0, truth_sd=2.0)
    windows = Windows(np.zeros((W, 8, 2)), np.zeros((W, 12, 2)), np.ones(W, bool),
                      np.array([f'seq{i % 7}' for i in range(W)]), np.arange(W) // 7 * 5,
                      np.zeros((W, 2)), np.full((W, 2), np.nan))
    keys = windows.keys()
    assert len(np.unique(keys)) == W and keys.dtype == np.int64
    np.testing.assert_array_equal(keys, windows.select(slice(None)).keys())
    levels = (0.6827, 0.9545, *CALIBRATION_LEVELS)
    full = hdr_inside(mean, cov, weight, truth, levels, keys=keys)
    order = rng.permutation(W)[: W // 3]
    part = hdr_inside(mean[order], cov[order], weight[order], truth[order], levels,
                      keys=keys[order])
    np.testing.assert_array_equal(part, full[order])
    stream_full = hdr_inside(mean, cov, weight, truth, levels)
    stream_part = hdr_inside(mean[order], cov[order], weight[order], truth[order], levels)
    assert (stream_part != stream_full[order]).any()
    # the keyed estimate is as good: coverage of the same mixtures agrees within MC noise
    assert abs(full.mean() - stream_full.mean()) < 0.01
    with pytest.raises(EvaluationError, match='keys'):
        score_predictions('m', Prediction(mean[:, None], cov[:, None], weight[:, None]),
                          truth[:, None].repeat(12, axis=1), np.ones(W, bool), horizons=(1,),
                          keys=keys[:10])


def core_and_wide(windows: int, wide_weight: float, wide_variance: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One step's mixture per window: a unit core at the origin and a wide component around
    it (``mean [W, 2, 2]``, ``cov [W, 2, 2, 2]``, ``weight [W, 2]``)."""
    mean = np.zeros((windows, 2, 2))
    cov = np.empty((windows, 2, 2, 2))
    cov[:, 0] = np.eye(2)
    cov[:, 1] = wide_variance * np.eye(2)
    return mean, cov, np.tile([1.0 - wide_weight, wide_weight], (windows, 1))


def test_hdr_coverage_of_a_mis_specified_heavy_tailed_mixture_converges() -> None:
    """Truth wider than the predicted mixture (as on real tracks): the default sample count
    gives the coverage of a large-sample reference to within 1.5 % at every level (the
    remaining Monte-Carlo bias grows with how unevenly the true points fall near a level)."""
    from uav_predict.metrics import CALIBRATION_LEVELS, hdr_inside

    rng = np.random.default_rng(7)
    W = 2000
    mean, cov, weight = core_and_wide(W, 0.1, 100.0)
    truth = rng.standard_normal((W, 2)) * np.where(rng.random(W) < 0.2, 15.0, 1.5)[:, None]
    keys = np.arange(W)
    levels = (0.6827, 0.9545, *CALIBRATION_LEVELS)
    reference = hdr_inside(mean, cov, weight, truth, levels, samples=10000, keys=keys).mean(0)
    default = hdr_inside(mean, cov, weight, truth, levels, keys=keys).mean(0)
    assert np.abs(default - reference).max() < 0.015, (default, reference)
    assert reference[1] < 0.9  # over-dispersed truth: the mixture is over-confident


def test_hdr_mass_is_stratified_over_components() -> None:
    """A narrow core (weight 0.95) and a wide component (weight 0.05, 20x the spread): the
    wide component's mass away from the core (about 0.048 of the total) has a lower density
    than any true point drawn near the core, more than 1 - 0.9545: every such point is inside
    the 2-sigma region. Drawing the component of each of 400 points (about 20 +- 4.4 wide
    draws) put about 1 in 40 of them outside (0.9745 measured); the same draw count per
    component gets it right."""
    from uav_predict.metrics import hdr_inside, mass_below

    rng = np.random.default_rng(8)
    W = 2000
    mean, cov, weight = core_and_wide(W, 0.05, 400.0)
    truth = 1.3 * rng.standard_normal((W, 2))
    keys = np.arange(W)
    below = mass_below(mean, cov, weight, truth, keys=keys)
    assert below.min() > 0.047
    inside = hdr_inside(mean, cov, weight, truth, (0.6827, 0.9545), keys=keys)
    assert inside[:, 1].all()
    reference = hdr_inside(mean, cov, weight, truth, (0.6827,), samples=10000, keys=keys)
    assert abs(inside[:, 0].mean() - reference.mean()) < 0.015


def test_drawn_hdr_contours_agree_with_the_coverage_test() -> None:
    """The density thresholds the example plots draw come from the same stratified draws as
    the coverage: a point is above a window's threshold exactly when the coverage test puts it
    inside, and for one Gaussian the threshold is the chi-square ellipse's density."""
    from uav_predict.metrics import hdr_inside, hdr_log_density_thresholds, mixture_log_prob

    rng = np.random.default_rng(9)
    W = 1500
    mean, cov, weight, truth = random_mixtures(rng, W, spread=3.0, scale=9.0, truth_sd=4.0)
    keys = np.arange(W)
    levels = (0.3, 0.6827, 0.9545)
    thresholds = hdr_log_density_thresholds(mean, cov, weight, levels, keys=keys)
    above = mixture_log_prob(mean, cov, weight, truth)[:, None] > thresholds
    inside = hdr_inside(mean, cov, weight, truth, levels, keys=keys)
    assert 0.2 < inside.mean() < 0.9
    assert (above == inside).mean() > 0.998
    # One component: the threshold converges to the density on the ellipse d^2 = chi2(p, 2).
    single = hdr_log_density_thresholds(mean[:200, :1], cov[:200, :1], np.ones((200, 1)),
                                        (0.6827,), samples=20000, keys=keys[:200])[:, 0]
    d2 = chi2.ppf(0.6827, 2)
    exact = -d2 / 2 - np.log(2 * np.pi) - 0.5 * np.log(np.linalg.det(cov[:200, 0]))
    np.testing.assert_allclose(single, exact, atol=0.05)
