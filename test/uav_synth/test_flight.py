"""Tests of the simulated flight: quadrotor model, nested PD controller, feasibility, flights."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uav_common.configuration import from_mapping
from uav_common.errors import ConfigError
from uav_synth.errors import InfeasibleError
from uav_synth.flight import (
    FlatOutputs,
    InfeasibleFlightError,
    Mixer,
    QuadrotorParams,
    SimulationConfig,
    check_flight_feasibility,
    fly_flat_outputs,
    fly_pd,
    fly_pd_batch,
    fly_trajectory,
)
from uav_synth.flight.flatness import FlatOutputsError
from uav_synth.flight.quadrotor import STATE_SIZE, state_derivative
from uav_synth.flight.simulate import initial_state

RATE_HZ = 500.0
PARAMS = QuadrotorParams()


def circle(radius_m: float, speed_mps: float, duration_s: float, *, yaw_rate: float = 0.0,
           height_m: float = 5.0) -> FlatOutputs:
    """A horizontal circle at constant speed, analytically differentiated, at RATE_HZ."""
    t = np.arange(round(duration_s * RATE_HZ) + 1) / RATE_HZ
    w = speed_mps / radius_m
    c, s, zero = np.cos(w * t), np.sin(w * t), np.zeros_like(t)
    return FlatOutputs(
        t_s=t,
        position_world=np.stack([radius_m * c, radius_m * s, zero + height_m], axis=1),
        velocity_world=np.stack([-radius_m * w * s, radius_m * w * c, zero], axis=1),
        acceleration_world=np.stack([-radius_m * w**2 * c, -radius_m * w**2 * s, zero], axis=1),
        jerk_world=np.stack([radius_m * w**3 * s, -radius_m * w**3 * c, zero], axis=1),
        yaw_rad=yaw_rate * t, yaw_rate_rad_s=zero + yaw_rate)


def hover(duration_s: float, position=(1.0, -2.0, 3.0), yaw: float = 0.4) -> FlatOutputs:
    t = np.arange(round(duration_s * RATE_HZ) + 1) / RATE_HZ
    zeros = np.zeros((len(t), 3))
    return FlatOutputs(t, np.tile(position, (len(t), 1)), zeros, zeros, zeros,
                       np.full(len(t), yaw), np.zeros(len(t)))


def climb(acceleration_mps2: float, duration_s: float = 1.0) -> FlatOutputs:
    """Straight up with constant acceleration from rest: tilt 0, constant thrust."""
    t = np.arange(round(duration_s * RATE_HZ) + 1) / RATE_HZ
    zero = np.zeros_like(t)

    def up(z: np.ndarray) -> np.ndarray:
        return np.stack([zero, zero, z], axis=1)

    return FlatOutputs(t, up(5 + acceleration_mps2 * t**2 / 2), up(acceleration_mps2 * t),
                       up(zero + acceleration_mps2), up(zero), zero, zero)


# --- model ------------------------------------------------------------------------------------

def test_default_vehicle_is_a_small_quadrotor() -> None:
    assert 0.5 <= PARAMS.mass_kg <= 1.5
    assert 2.0 <= PARAMS.thrust_to_weight <= 3.0


@pytest.mark.parametrize(('changes', 'field'), [
    ({'mass_kg': -1.0}, 'mass_kg'),
    ({'mass_kg': float('nan')}, 'mass_kg'),
    ({'inertia_kgm2': (1e-3, 0.0, 1e-3)}, 'inertia_kgm2'),
    ({'max_rotor_thrust_n': 1.0}, 'max_rotor_thrust_n'),  # cannot lift 0.5 kg with 4 N
    ({'max_tilt_rad': 2.0}, 'max_tilt_rad'),
])
def test_invalid_parameters_name_the_field(changes: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        QuadrotorParams(**changes)


def test_parameters_load_from_mapping_and_reject_unknown_keys() -> None:
    params = from_mapping(QuadrotorParams, {'mass_kg': 1.0, 'inertia_kgm2': [1e-2, 1e-2, 2e-2],
                                            'max_rotor_thrust_n': 6.0})
    assert params.inertia_kgm2 == (1e-2, 1e-2, 2e-2)
    with pytest.raises(ConfigError, match='mass_g'):
        from_mapping(QuadrotorParams, {'mass_g': 500})


def test_mixer_round_trip_and_saturation() -> None:
    mixer = Mixer(PARAMS)
    rng = np.random.default_rng(3)
    feasible = rng.uniform(0.2, PARAMS.max_rotor_thrust_n - 0.2, size=(50, 4))  # [N, 4] N
    wrench = mixer.wrench(feasible)
    clipped, unclipped = mixer.rotor_thrusts(wrench)
    np.testing.assert_allclose(clipped, feasible, atol=1e-12)
    np.testing.assert_allclose(unclipped, feasible, atol=1e-12)
    excessive = np.array([[5 * PARAMS.weight_n, 0.0, 0.0, 0.0],  # too much thrust
                          [PARAMS.weight_n, 2.0, 0.0, 0.0],  # too much roll moment
                          [0.0, 0.0, 0.0, 0.1]])  # a yaw moment needs negative thrust
    clipped, unclipped = mixer.rotor_thrusts(excessive)
    assert np.all(clipped >= 0) and np.all(clipped <= PARAMS.max_rotor_thrust_n)
    assert np.all(np.any(clipped != unclipped, axis=1))


def test_moment_signs_follow_the_body_axes() -> None:
    """A positive moment about a body axis accelerates rotation about that axis, and thrust
    accelerates along body z wherever that points."""
    mixer = Mixer(PARAMS)
    state = np.zeros((1, STATE_SIZE))
    tilt = Rotation.from_euler('xyz', [0.3, -0.2, 1.0])
    state[0, 6:10] = tilt.as_quat()
    for axis in range(3):
        wrench = np.zeros((1, 4))
        wrench[0, 0] = PARAMS.weight_n
        wrench[0, 1 + axis] = 0.01
        thrusts, _ = mixer.rotor_thrusts(wrench)
        derivative = state_derivative(state, mixer.wrench(thrusts), PARAMS)
        angular = derivative[0, 10:13]
        assert angular[axis] > 0
        assert np.allclose(np.delete(angular, axis), 0.0, atol=1e-12)
    wrench = np.array([[2 * PARAMS.weight_n, 0.0, 0.0, 0.0]])
    acceleration = state_derivative(state, wrench, PARAMS)[0, 3:6]
    expected = tilt.apply([0, 0, 2 * PARAMS.gravity_mps2]) - [0, 0, PARAMS.gravity_mps2]
    np.testing.assert_allclose(acceleration, expected, atol=1e-12)


def test_free_fall_and_torque_free_spin() -> None:
    """No thrust: ballistic fall; spin about a principal axis keeps its rate (RK4 is exact
    to the integration tolerance)."""
    params = PARAMS.replace(drag_coefficient_n_s_per_m=0.0)
    state = np.zeros((1, STATE_SIZE))
    state[0, 9] = 1.0
    state[0, 12] = 2.0  # rad/s about body z
    t = np.arange(501) / RATE_HZ  # 1 s
    reference = FlatOutputs(t, np.zeros((501, 3)), np.zeros((501, 3)), np.zeros((501, 3)),
                            np.zeros((501, 3)), np.zeros(501), np.zeros(501))
    # The controller would fight the fall: integrate the model alone.
    from uav_synth.flight.quadrotor import rk4_step
    for _ in range(500):
        state = rk4_step(state, np.zeros((1, 4)), params, 1 / RATE_HZ)
    np.testing.assert_allclose(state[0, 0:3], [0, 0, -0.5 * params.gravity_mps2], atol=1e-9)
    np.testing.assert_allclose(state[0, 10:13], [0, 0, 2.0], atol=1e-12)
    yaw = Rotation.from_quat(state[0, 6:10]).as_euler('xyz')[2]
    assert yaw == pytest.approx(2.0, abs=1e-9)
    assert len(reference) == 501


# --- controller -------------------------------------------------------------------------------

def test_hover_is_stable_from_an_offset() -> None:
    """Released 0.5 m off and tilted 10 degrees, the vehicle settles onto the hover point."""
    reference = hover(6.0)
    start = initial_state(reference, PARAMS)
    start[0:3] += [0.5, -0.3, 0.4]
    start[6:10] = (Rotation.from_euler('x', 10, degrees=True)
                   * Rotation.from_quat(start[6:10])).as_quat()
    flight = fly_flat_outputs([reference], initial_states=start[None])[0]
    error = flight.tracking_error_m
    assert error[0] > 0.6
    assert error[-500:].max() < 1e-3  # last second
    assert np.all(np.diff(error[::250]) < 1e-3)  # shrinks (0.5 s samples), never grows
    assert not flight.saturated[-500:].any()
    yaw = flight.rotation[-1].as_euler('ZYX')[0]
    assert yaw == pytest.approx(0.4, abs=1e-3)


def test_exact_hover_stays_put() -> None:
    flight = fly_flat_outputs([hover(2.0)])[0]
    assert flight.tracking_error_m.max() < 1e-9
    np.testing.assert_allclose(flight.rotor_thrusts_n, PARAMS.weight_n / 4, rtol=1e-9)


@pytest.mark.parametrize('yaw_rate', [0.0, 0.5])
def test_tracks_a_slow_circle_within_centimetres(yaw_rate: float) -> None:
    flight = fly_flat_outputs([circle(4.0, 1.5, 6.0, yaw_rate=yaw_rate)])[0]
    assert flight.tracking_error_m.max() < 0.02
    assert not flight.saturated.any()
    heading = flight.rotation.apply([1.0, 0.0, 0.0])
    yaw = np.unwrap(np.arctan2(heading[:, 1], heading[:, 0]))
    np.testing.assert_allclose(yaw, yaw_rate * flight.t_s, atol=2e-3)


def test_feed_forward_is_exact_without_drag() -> None:
    """With the drag removed the controller's model is exact: differential flatness alone
    flies the circle; what is left is the zero-order hold of each 2 ms control step."""
    params = PARAMS.replace(drag_coefficient_n_s_per_m=0.0)
    reference = circle(3.0, 3.0, 4.0, yaw_rate=0.3)
    exact = fly_flat_outputs([reference], params=params)[0]
    with_drag = fly_flat_outputs([reference])[0]
    assert exact.tracking_error_m.max() < 1e-3
    assert with_drag.tracking_error_m.max() > 20 * exact.tracking_error_m.max()


def test_batched_flights_equal_single_flights() -> None:
    references = [circle(4.0, 1.0, 2.0), hover(3.0), circle(3.0, 2.0, 1.0, yaw_rate=0.2)]
    batch = fly_flat_outputs(references)
    for reference, flown in zip(references, batch, strict=True):
        single = fly_flat_outputs([reference])[0]
        assert len(flown.t_s) == len(reference)
        np.testing.assert_allclose(flown.position_world, single.position_world, atol=1e-12)


# --- feasibility and saturation ---------------------------------------------------------------

def test_tilt_infeasible_plan_is_refused_with_time_and_values() -> None:
    # Centripetal 14 m/s^2: needs a 55 degree tilt but only 1.7 g of thrust (< 2.25 g usable).
    reference = circle(2.0, np.sqrt(14.0 * 2.0), 3.0)
    report = check_flight_feasibility(reference, PARAMS)
    assert [v.quantity for v in report.violations] == ['tilt']
    violation = report.violations[0]
    assert violation.required == pytest.approx(np.degrees(np.arctan2(14.0, 9.81)), abs=0.1)
    assert violation.available == pytest.approx(np.degrees(PARAMS.max_tilt_rad))
    with pytest.raises(InfeasibleFlightError, match=r'tilt at t=\d\.\d{3} s: plan needs 55.0 deg'):
        fly_flat_outputs([reference])


def test_thrust_infeasible_plan_is_refused() -> None:
    reference = climb(14.0)  # 0.5 kg * 23.8 m/s^2 = 11.9 N > 11.2 N usable
    report = check_flight_feasibility(reference, PARAMS)
    assert [v.quantity for v in report.violations] == ['thrust']
    # The drag grows with the climb speed, so the worst moment is the end (14 m/s).
    drag = PARAMS.drag_coefficient_n_s_per_m * 14.0
    assert report.violations[0].time_s == pytest.approx(1.0)
    assert report.violations[0].required == pytest.approx(0.5 * (14.0 + 9.81) + drag)
    with pytest.raises(InfeasibleError, match=r'thrust at t=1\.000 s: plan needs 12\.6 N'):
        fly_flat_outputs([reference])
    # Just inside the limits the same shape is accepted and flown.
    assert check_flight_feasibility(climb(11.0), PARAMS).feasible


def test_saturation_is_respected_when_an_infeasible_plan_is_forced() -> None:
    """Flown anyway (feasibility check off), every rotor stays in [0, f_max] and the motion
    never needs more force than the saturated rotors give."""
    reference = climb(25.0)
    config = SimulationConfig(check_feasibility=False)
    flight = fly_flat_outputs([reference], config=config)[0]
    assert flight.saturated.any()
    assert flight.rotor_thrusts_n.min() >= 0.0
    assert flight.rotor_thrusts_n.max() <= PARAMS.max_rotor_thrust_n
    assert flight.rotor_commands_n.max() > PARAMS.max_rotor_thrust_n
    acceleration = np.diff(flight.velocity_world, axis=0) * RATE_HZ  # [K-1, 3] m/s^2
    force = PARAMS.mass_kg * acceleration + PARAMS.drag_coefficient_n_s_per_m * (
        flight.velocity_world[:-1] + flight.velocity_world[1:]) / 2
    force[:, 2] += PARAMS.weight_n
    assert np.linalg.norm(force, axis=1).max() <= PARAMS.max_collective_thrust_n * (1 + 1e-3)
    assert flight.tracking_error_m.max() > 0.1  # the plan was not achieved


def test_bad_reference_is_reported() -> None:
    reference = circle(2.0, 1.0, 0.1)
    position = reference.position_world.copy()
    position[7, 1] = np.nan
    with pytest.raises(FlatOutputsError, match=r'position_world.*sample 7'):
        FlatOutputs(reference.t_s, position, reference.velocity_world,
                    reference.acceleration_world, reference.jerk_world, reference.yaw_rad,
                    reference.yaw_rate_rad_s)
    with pytest.raises(ValueError, match='not sampled at 200'):
        fly_flat_outputs([reference], config=SimulationConfig(rate_hz=200.0))
    with pytest.raises(ConfigError, match='rate_hz'):
        SimulationConfig(rate_hz=0.0)


# --- minimum-snap trajectories ----------------------------------------------------------------

WAYPOINTS = np.array([[0.0, 0.0, 2.0], [3.0, 1.0, 3.0], [5.0, -2.0, 2.5], [8.0, 0.0, 3.0]])


def plan(speed_mps: float):
    planning = pytest.importorskip('uav_synth.mst.planning')
    times = np.linalg.norm(np.diff(WAYPOINTS, axis=0), axis=1) / speed_mps
    return planning.plan_flat_trajectory(WAYPOINTS, times, yaw_rad=[0.0, 0.5, 1.0, 0.2])


def test_tracks_a_slow_minimum_snap_trajectory() -> None:
    trajectory = plan(1.0)
    flight = fly_trajectory(trajectory)
    assert flight.t_s[-1] >= trajectory.duration_s
    assert flight.tracking_error_m.max() < 0.03
    assert not flight.saturated.any()
    t = np.linspace(0.0, trajectory.duration_s, 50)
    points, yaw = fly_pd(trajectory, t)
    np.testing.assert_allclose(points, flight.position_at(t), atol=1e-12)
    assert np.abs(points - trajectory.position.evaluate(t)).max() < 0.03
    assert np.abs(yaw - trajectory.yaw.evaluate(t)[:, 0]).max() < 0.02


def test_aggressive_minimum_snap_trajectory_is_refused() -> None:
    with pytest.raises(InfeasibleFlightError, match='thrust at t='):
        fly_trajectory(plan(5.0))


def test_flight_interpolation_matches_the_simulation_samples() -> None:
    flight = fly_flat_outputs([circle(4.0, 2.0, 2.0)])[0]
    np.testing.assert_allclose(flight.position_at(flight.t_s[::7]), flight.position_world[::7],
                               atol=1e-12)
    between = (flight.t_s[10:20] + flight.t_s[11:21]) / 2
    midpoint = (flight.position_world[10:20] + flight.position_world[11:21]) / 2
    np.testing.assert_allclose(flight.position_at(between), midpoint, atol=1e-5)
    with pytest.raises(ValueError, match='outside the flight'):
        flight.position_at([flight.t_s[-1] + 0.1])


# --- report -------------------------------------------------------------------------------------

@pytest.mark.slow
def test_flight_report_writes_figure_and_tables(tmp_path) -> None:
    pytest.importorskip('uav_synth.pipeline')
    from uav_synth.cli import main

    out = tmp_path / 'report'
    assert main(['flight-report', '--count', '2', '--seed', '4', '--out', str(out),
                 '--rate-hz', '200']) == 0
    assert (out / 'flight.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    lines = (out / 'tracking_error.csv').read_text().splitlines()
    assert lines[0].split(',')[:3] == ['speed_bin_mps', 'flights', 'frames']
    rows = [line.split(',') for line in lines[1:]]
    assert sum(int(r[1]) for r in rows) == 2
    for row in rows:
        if int(row[1]):
            mean_m, max_m, mean_px, max_px = map(float, row[3:])
            assert 0 < mean_m <= max_m < 0.2 and 0 < mean_px <= max_px
    assert '| average speed (m/s) |' in (out / 'tracking_error.md').read_text()
    assert main(['flight-report', '--count', '2', '--out', str(out)]) == 2  # exists


@pytest.mark.slow
def test_a_pd_flight_does_not_depend_on_its_batch_and_infeasible_plans_are_isolated() -> None:
    slow, slower, aggressive = plan(1.0), plan(0.7), plan(5.0)
    times = [np.linspace(0.0, p.duration_s, 40) for p in (slow, aggressive, slower)]
    results = fly_pd_batch([slow, aggressive, slower], times)
    assert isinstance(results[1], InfeasibleFlightError)
    with pytest.raises(InfeasibleFlightError):
        fly_pd(aggressive, times[1])
    for trajectory, t, result in ((slow, times[0], results[0]), (slower, times[2], results[2])):
        points, yaw = fly_pd(trajectory, t)
        # Equal to rounding: the mixer's small BLAS products round by operand alignment.
        np.testing.assert_allclose(result[0], points, atol=1e-12)
        np.testing.assert_allclose(result[1], yaw, atol=1e-12)
