"""The moment-preserving mixture reduction (Runnalls' merging) of forecasts: property tests
(hypothesis) of what every reduction keeps, and the pairs it chooses."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uav_predict.predictors.base import Prediction
from uav_predict.predictors.mixture_reduction import FULL_MIXTURE, reduce_mixture


def _mixtures(seed: int, B: int, N: int, K: int, *, zeros: int = 0,
              scale_px: float = 100.0) -> Prediction:
    """Random forecasts: means within ``scale_px``, covariances from 1e-3 to 1e4 px²
    (elongated and tilted), weights from 1e-6 to 1 (``zeros`` of them 0 per step)."""
    rng = np.random.default_rng(seed)
    mean = rng.normal(300.0, scale_px, (B, N, K, 2))
    angle = rng.uniform(0, np.pi, (B, N, K))
    rotation = np.stack([np.stack([np.cos(angle), -np.sin(angle)], -1),
                         np.stack([np.sin(angle), np.cos(angle)], -1)], -2)
    sigma2 = 10.0 ** rng.uniform(-3, 4, (B, N, K, 2))
    cov = rotation @ (sigma2[..., :, None] * np.eye(2)) @ np.swapaxes(rotation, -1, -2)
    cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
    weight = 10.0 ** rng.uniform(-6, 0, (B, N, K))
    if zeros:
        weight[..., rng.permutation(K)[:zeros]] = 0.0
    return Prediction(mean, cov, weight / weight.sum(axis=-1, keepdims=True))


cases = st.tuples(st.integers(0, 2**32 - 1), st.integers(1, 4), st.integers(1, 3),
                  st.integers(1, 16), st.integers(1, 5))


@settings(max_examples=150, deadline=None)
@given(cases)
def test_the_mixture_mean_covariance_and_weight_sum_are_kept(case):
    seed, B, N, K, target = case
    made = _mixtures(seed, B, N, K)
    reduced = reduce_mixture(made, target)
    assert reduced.components == min(K, target)
    np.testing.assert_allclose(reduced.weight.sum(axis=-1), made.weight.sum(axis=-1),
                               rtol=1e-12)
    np.testing.assert_allclose(reduced.point_px(), made.point_px(), rtol=1e-9, atol=1e-9)
    want = made.moment_matched_cov_px2()
    got = reduced.moment_matched_cov_px2()
    scale = np.abs(want).max(axis=(-1, -2), keepdims=True)
    assert (np.abs(got - want) <= 1e-9 * scale).all()


@settings(max_examples=150, deadline=None)
@given(cases)
def test_covariances_stay_symmetric_positive_definite(case):
    seed, B, N, K, target = case
    reduced = reduce_mixture(_mixtures(seed, B, N, K), target)
    cov = reduced.cov_px2
    assert np.array_equal(cov, np.swapaxes(cov, -1, -2))
    assert (np.linalg.eigvalsh(cov) > 0).all()
    assert (reduced.weight >= 0).all() and reduced.is_finite()


@settings(max_examples=100, deadline=None)
@given(cases, st.integers(0, 15))
def test_zero_weight_components_are_dropped_first(case, zeros):
    seed, B, N, K, target = case
    zeros = min(zeros, K - 1)
    made = _mixtures(seed, B, N, K, zeros=zeros)
    reduced = reduce_mixture(made, target)
    positive = (reduced.weight > 0).sum(axis=-1)
    assert (positive == min(K - zeros, target)).all()
    if K > target >= K - zeros:  # nothing to merge: the positive ones, unchanged, in order
        kept = made.weight[0, 0] > 0
        assert np.array_equal(reduced.mean_px[0, 0, :kept.sum()], made.mean_px[0, 0, kept])
        assert np.array_equal(reduced.cov_px2[0, 0, :kept.sum()], made.cov_px2[0, 0, kept])
        assert (reduced.weight[..., kept.sum():] == 0).all()


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 5))
def test_identity_when_the_mixture_is_small_enough(seed, K):
    made = _mixtures(seed, 2, 3, K)
    assert reduce_mixture(made, K) is made
    assert reduce_mixture(made, K + 3) is made
    assert reduce_mixture(made, FULL_MIXTURE) is made


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 14), st.integers(1, 3))
def test_identical_components_reduce_exactly(seed, K, target):
    one = _mixtures(seed, 2, 2, 1)
    weight = np.random.default_rng(seed).uniform(0.1, 1.0, (2, 2, K))
    made = Prediction(np.repeat(one.mean_px, K, axis=2), np.repeat(one.cov_px2, K, axis=2),
                      weight / weight.sum(axis=-1, keepdims=True))
    reduced = reduce_mixture(made, target)
    assert np.array_equal(reduced.mean_px, np.repeat(one.mean_px, min(K, target), axis=2))
    assert np.array_equal(reduced.cov_px2, np.repeat(one.cov_px2, min(K, target), axis=2))
    np.testing.assert_allclose(reduced.weight.sum(axis=-1), 1.0, rtol=1e-12)


@settings(max_examples=40, deadline=None)
@given(cases)
def test_a_track_reduces_the_same_alone_as_in_a_batch(case):
    seed, B, N, K, target = case
    made = _mixtures(seed, B + 3, N, K)
    batch = reduce_mixture(made, target)
    for b in range(B + 3):
        alone = reduce_mixture(made.select(slice(b, b + 1)), target)
        for got, want in ((alone.mean_px, batch.mean_px), (alone.cov_px2, batch.cov_px2),
                          (alone.weight, batch.weight)):
            assert np.array_equal(got, want[b:b + 1])


def test_the_closest_pair_is_merged_and_kept_in_place():
    """Two near-identical components and a far one: Runnalls merges the near pair, into the
    first's place; a heavy far component outweighs a light near one."""
    cov = np.broadcast_to(np.eye(2), (1, 1, 3, 2, 2)).copy()
    mean = np.array([[[[0.0, 0.0], [50.0, 0.0], [0.1, 0.0]]]])
    made = Prediction(mean, cov, np.array([[[0.4, 0.3, 0.3]]]))
    reduced = reduce_mixture(made, 2)
    np.testing.assert_allclose(reduced.mean_px[0, 0], [[0.0 + 0.3 / 0.7 * 0.1, 0.0],
                                                       [50.0, 0.0]])
    np.testing.assert_allclose(reduced.weight[0, 0], [0.7, 0.3])
    # one Gaussian: exactly the moment-matched one
    single = reduce_mixture(made, 1)
    np.testing.assert_allclose(single.mean_px[:, :, 0], made.point_px(), rtol=1e-12)
    np.testing.assert_allclose(single.cov_px2[:, :, 0], made.moment_matched_cov_px2(),
                               rtol=1e-12)


def test_a_negative_count_is_refused():
    with pytest.raises(ValueError, match='components=-1 is invalid'):
        reduce_mixture(_mixtures(0, 1, 1, 4), -1)
