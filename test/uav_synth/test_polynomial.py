"""Tests of PiecewisePolynomial: evaluation against numpy.polynomial, sampling, exact costs."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.polynomial import polynomial as npoly
from scipy import integrate

from uav_common.errors import ConfigError
from uav_synth.mst.polynomial import PiecewisePolynomial, unit_cost_matrix


@pytest.fixture
def poly() -> PiecewisePolynomial:
    rng = np.random.default_rng(7)
    return PiecewisePolynomial(rng.normal(size=(4, 8, 3)), np.array([0.1, 2.0, 30.0, 0.7]))


@pytest.mark.parametrize('order', [0, 1, 2, 3, 4, 6, 7])
def test_evaluate_matches_numpy_polynomial_with_chain_rule(poly: PiecewisePolynomial,
                                                           order: int) -> None:
    rng = np.random.default_rng(order)
    t = np.sort(rng.uniform(0.0, poly.duration_s, 200))
    values = poly.evaluate(t, order)  # [T, 3]
    for k, (t_k, value) in enumerate(zip(t, values, strict=True)):
        i = int(np.searchsorted(poly.breakpoints_s, t_k, side='right') - 1)
        T = poly.segment_times_s[i]
        tau = (t_k - poly.breakpoints_s[i]) / T
        for d in range(3):
            derivative = npoly.polyder(poly.coefficients[i, :, d], order)
            expected = npoly.polyval(tau, derivative) / T**order
            assert value[d] == pytest.approx(expected, rel=1e-10, abs=1e-10 / T**order), (
                f'sample {k}, segment {i}, dimension {d}, derivative {order}')


def test_breakpoints_and_end_belong_to_a_segment(poly: PiecewisePolynomial) -> None:
    np.testing.assert_allclose(poly.breakpoints_s, [0.0, 0.1, 2.1, 32.1, 32.8])
    end = poly.evaluate([poly.duration_s])[0]
    np.testing.assert_allclose(end, poly.coefficients[-1].sum(axis=0))
    start_of_second = poly.evaluate(poly.breakpoints_s[1])
    np.testing.assert_allclose(start_of_second, poly.coefficients[1, 0])


def test_derivative_above_degree_is_zero(poly: PiecewisePolynomial) -> None:
    assert np.all(poly.evaluate([0.5, 3.0], 8) == 0.0)
    assert poly.evaluate([0.5, 3.0], 7).any()


def test_sample_spacing_and_range(poly: PiecewisePolynomial) -> None:
    t, values = poly.sample(10.0)
    assert t[0] == 0.0
    np.testing.assert_allclose(np.diff(t), 0.1)
    assert t[-1] <= poly.duration_s < t[-1] + 0.1
    assert values.shape == (t.size, 3)
    np.testing.assert_allclose(values, poly.evaluate(t))


def test_at_vertices_matches_evaluate_from_each_side(poly: PiecewisePolynomial) -> None:
    left, right = poly.at_vertices(2)
    assert np.isnan(left[0]).all() and np.isnan(right[-1]).all()
    np.testing.assert_allclose(right[:-1], poly.evaluate(poly.breakpoints_s[:-1], 2))
    eps = 1e-7
    for v in range(1, poly.segment_count + 1):
        i = v - 1
        expected = poly.evaluate([poly.breakpoints_s[v] - eps * poly.segment_times_s[i]], 2)[0]
        np.testing.assert_allclose(left[v], expected, rtol=1e-5, err_msg=f'vertex {v}')


@pytest.mark.parametrize('order', [2, 4])
def test_derivative_cost_equals_numeric_integral(poly: PiecewisePolynomial, order: int) -> None:
    total = 0.0
    for i in range(poly.segment_count):
        a, b = poly.breakpoints_s[i], poly.breakpoints_s[i + 1]

        def integrand(t: float) -> float:
            # quad samples interior points only, so each lies inside segment i
            return float(np.sum(poly.evaluate([t], order) ** 2))

        value, _ = integrate.quad(integrand, a, b, epsabs=0, epsrel=1e-12, limit=200)
        total += value
    assert poly.derivative_cost(order) == pytest.approx(total, rel=1e-9)


def test_unit_cost_matrix_is_symmetric_psd() -> None:
    Q = unit_cost_matrix(7, 4)
    np.testing.assert_array_equal(Q, Q.T)
    eigenvalues = np.linalg.eigvalsh(Q)
    assert eigenvalues.min() > -1e-9 * eigenvalues.max()
    assert np.all(Q[:4] == 0) and np.all(Q[:, :4] == 0)  # cubic terms have no snap


def test_scaled_in_time_scales_derivatives(poly: PiecewisePolynomial) -> None:
    slow = poly.scaled_in_time(2.5)
    assert slow.duration_s == pytest.approx(2.5 * poly.duration_s)
    t = np.linspace(0, poly.duration_s, 50)
    for order in range(4):
        np.testing.assert_allclose(slow.evaluate(2.5 * t, order),
                                   poly.evaluate(t, order) / 2.5**order, rtol=1e-9,
                                   atol=1e-12, err_msg=f'derivative {order}')


def test_one_dimensional_coefficients_are_accepted() -> None:
    poly = PiecewisePolynomial(np.array([[1.0, 2.0], [3.0, -1.0]]), [1.0, 1.0])
    assert poly.dimension == 1
    np.testing.assert_allclose(poly.evaluate([0.5, 1.5])[:, 0], [2.0, 2.5])


def test_arrays_are_immutable(poly: PiecewisePolynomial) -> None:
    with pytest.raises(ValueError, match='read-only'):
        poly.coefficients[0, 0, 0] = 1.0


@pytest.mark.parametrize(('coefficients', 'times', 'match'), [
    (np.zeros((2, 8, 3)), [1.0], 'segment_times_s has 1 entries'),
    (np.zeros((2, 8, 3)), [1.0, 0.0], r'segment_times_s\[1\]=0.0'),
    (np.zeros((2, 8, 3)), [1.0, np.nan], r'segment_times_s\[1\]=nan'),
    (np.full((1, 8, 3), np.nan), [1.0], 'NaN'),
    (np.zeros((0, 8, 3)), [], 'shape'),
])
def test_bad_construction_is_rejected(coefficients: np.ndarray, times: list[float],
                                      match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        PiecewisePolynomial(coefficients, times)


def test_bad_evaluation_arguments_are_rejected(poly: PiecewisePolynomial) -> None:
    with pytest.raises(ConfigError, match='NaN'):
        poly.evaluate([0.0, np.nan])
    with pytest.raises(ConfigError, match='derivative=-1'):
        poly.evaluate([0.0], -1)
    with pytest.raises(ConfigError, match='rate_hz=0'):
        poly.sample(0)
