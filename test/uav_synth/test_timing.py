"""Tests of segment time allocation, the feasibility check and time rescaling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uav_common.errors import ConfigError
from uav_synth.errors import InfeasibleError
from uav_synth.mst.planning import plan_flat_trajectory
from uav_synth.mst.timing import (
    STANDARD_GRAVITY_MPS2,
    VehicleLimits,
    allocate_segment_times,
    check_feasibility,
    rescale_to_limits,
)

UNLIMITED = VehicleLimits(None, None, None, None, None)


def test_allocation_is_distance_over_speed() -> None:
    waypoints = np.array([[0, 0, 0], [3, 4, 0], [3, 4, 12]], dtype=float)
    np.testing.assert_allclose(allocate_segment_times(waypoints, 2.0), [2.5, 6.0])
    np.testing.assert_allclose(allocate_segment_times(waypoints, 2.0, min_segment_time_s=3.0),
                               [3.0, 6.0])


@pytest.mark.parametrize(('waypoints', 'speed', 'match'), [
    ([[0, 0, 0]], 1.0, r'\[M >= 2'),
    ([[0, 0, 0], [1, 1, 1], [1, 1, 1]], 1.0, r'waypoints_world\[1\] and waypoints_world\[2\]'),
    ([[0, 0, 0], [np.nan, 1, 1]], 1.0, r'waypoints_world\[1\]'),
    ([[0, 0, 0], [1, 1, 1]], 0.0, 'speed_mps=0.0'),
    ([[0, 0, 0], [1, 1, 1]], math.inf, 'speed_mps=inf'),
])
def test_allocation_rejects_bad_input(waypoints: list, speed: float, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        allocate_segment_times(np.array(waypoints, dtype=float), speed)


def test_rest_to_rest_speed_peak_matches_closed_form() -> None:
    # One min-snap segment from rest to rest: p = L (35 s^4 - 84 s^5 + 70 s^6 - 20 s^7),
    # whose speed peaks at s = 1/2 with 140/64 L/T.
    length, duration = 10.0, 4.0
    trajectory = plan_flat_trajectory([[0, 0, 5], [length, 0, 5]], [duration])
    report = check_feasibility(trajectory, UNLIMITED, samples_per_segment=101)
    assert report.max_speed_mps == pytest.approx(140 / 64 * length / duration, rel=1e-9)
    assert report.feasible
    assert report.min_thrust_per_mass_mps2 <= STANDARD_GRAVITY_MPS2
    assert report.max_tilt_rad > 0


def test_vertical_flight_has_no_tilt_and_thrust_is_a_plus_g() -> None:
    trajectory = plan_flat_trajectory([[0, 0, 0], [0, 0, 10]], [3.0])
    report = check_feasibility(trajectory, UNLIMITED, samples_per_segment=101)
    assert report.max_tilt_rad == pytest.approx(0.0, abs=1e-9)
    assert report.max_thrust_per_mass_mps2 == pytest.approx(
        STANDARD_GRAVITY_MPS2 + report.max_acceleration_mps2, rel=1e-9)


def test_violations_are_named() -> None:
    trajectory = plan_flat_trajectory([[0, 0, 0], [20, 0, 0]], [1.0])
    report = check_feasibility(trajectory, VehicleLimits(max_speed_mps=5.0))
    assert not report.feasible
    assert any(v.startswith('max_speed_mps') for v in report.violations)


def test_rescale_speed_and_acceleration_exactly() -> None:
    trajectory = plan_flat_trajectory([[0, 0, 0], [10, 5, 0], [20, 0, 3]], [1.0, 1.5])
    before = check_feasibility(trajectory, UNLIMITED)
    limits = VehicleLimits(max_speed_mps=before.max_speed_mps / 3, max_acceleration_mps2=None,
                           max_thrust_per_mass_mps2=None, max_tilt_rad=None)
    slow, alpha = rescale_to_limits(trajectory, limits)
    assert alpha == pytest.approx(3.0, rel=1e-6)
    np.testing.assert_allclose(slow.segment_times_s, 3.0 * trajectory.segment_times_s,
                               rtol=1e-6)
    assert check_feasibility(slow, limits).feasible
    limits = VehicleLimits(max_speed_mps=None, max_acceleration_mps2=before.max_acceleration_mps2
                           / 4, max_thrust_per_mass_mps2=None, max_tilt_rad=None)
    _, alpha = rescale_to_limits(trajectory, limits)
    assert alpha == pytest.approx(2.0, rel=1e-6)


def test_rescale_tilt_by_bisection_is_nearly_minimal() -> None:
    trajectory = plan_flat_trajectory([[0, 0, 0], [10, 5, 0], [20, 0, 3]], [1.0, 1.5])
    limits = VehicleLimits(max_speed_mps=None, max_acceleration_mps2=None,
                           max_thrust_per_mass_mps2=None, max_tilt_rad=math.radians(20))
    slow, alpha = rescale_to_limits(trajectory, limits, tolerance=1e-4)
    assert alpha > 1.0
    assert check_feasibility(slow, limits).feasible
    faster = trajectory.scaled_in_time(alpha * (1 - 1e-3))
    assert not check_feasibility(faster, limits).feasible, 'alpha is not close to minimal'


def test_feasible_trajectory_is_left_alone() -> None:
    trajectory = plan_flat_trajectory([[0, 0, 0], [1, 0, 0]], [10.0])
    same, alpha = rescale_to_limits(trajectory, VehicleLimits())
    assert alpha == 1.0 and same is trajectory


def test_rescale_gives_up_past_max_factor() -> None:
    trajectory = plan_flat_trajectory([[0, 0, 0], [1000, 0, 0]], [0.5])
    with pytest.raises(InfeasibleError, match='10 times slower'):
        rescale_to_limits(trajectory, VehicleLimits(max_speed_mps=1.0), max_factor=10.0)


@pytest.mark.parametrize(('kwargs', 'match'), [
    ({'max_thrust_per_mass_mps2': 9.0}, 'cannot hover'),
    ({'max_tilt_rad': 0.0}, 'max_tilt_rad=0.0'),
    ({'max_speed_mps': -1.0}, 'max_speed_mps=-1.0'),
    ({'min_thrust_per_mass_mps2': 10.0}, 'min_thrust_per_mass_mps2=10.0'),
])
def test_limits_are_validated(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        VehicleLimits(**kwargs)
