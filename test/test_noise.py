"""uav_common.noise: the AR(1) recurrence, one coefficient (scipy's lfilter) or many (a loop)."""

from __future__ import annotations

import numpy as np
import pytest

from uav_common.noise import ar1_filter


@pytest.mark.parametrize('dtype', [np.float64, np.float32])
@pytest.mark.parametrize('phi', [0.0, 0.5, 0.95])
def test_one_coefficient_gives_the_numbers_of_the_loop(dtype: type, phi: float) -> None:
    """Windows sharing one ``phi`` (lfilter) get the bytes that the loop gives them when a
    window with another ``phi`` joins the call."""
    white = np.random.default_rng(7).standard_normal((3, 500, 2)).astype(dtype)
    shared = ar1_filter(white[:2], np.array([phi, phi]))
    mixed = ar1_filter(white, np.array([phi, phi, 0.3 if phi != 0.3 else 0.6]))
    assert shared.dtype == mixed.dtype == dtype
    np.testing.assert_array_equal(shared, mixed[:2])


def test_the_series_is_stationary_with_unit_variance_and_lag_correlation_phi() -> None:
    phi = 0.8
    x = ar1_filter(np.random.default_rng(1).standard_normal((1, 200_000, 1)), np.array([phi]))
    series = x[0, :, 0]
    assert abs(series.var() - 1.0) < 0.02
    assert abs(np.corrcoef(series[:-1], series[1:])[0, 1] - phi) < 0.01
    np.testing.assert_array_equal(x[0, 0], np.random.default_rng(1).standard_normal(1))
