"""Fly planned trajectories with the quadrotor model and the nested PD controller.

Fixed-step RK4 (500 Hz by default) with the controller's rotor thrusts held over each step,
as an on-board loop at that rate would. Many flights integrate together as one batch
(``[N, 13]`` state), which is where the speed comes from: the per-step cost is numpy call
overhead, nearly independent of N. Flights of different length are padded with their final
hover and cut back afterwards.

Every plan is checked for feasibility (thrust, tilt, body rate from its flat outputs) before
it is flown; an infeasible plan raises :class:`InfeasibleFlightError` instead of being flown
with saturated motors.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicHermiteSpline
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from uav_common.configuration import require
from uav_synth.errors import InfeasibleError
from uav_synth.flight.controller import ControllerGains, ControlReference, NestedPDController
from uav_synth.flight.feasibility import InfeasibleFlightError, check_flight_feasibility
from uav_synth.flight.flatness import FlatOutputs, flat_inputs, flat_outputs_from_trajectory
from uav_synth.flight.quadrotor import (
    ANGULAR_VELOCITY,
    POSITION,
    QUATERNION,
    STATE_SIZE,
    VELOCITY,
    QuadrotorParams,
    rk4_step,
)

FloatArray = NDArray[np.float64]
LOGGER = logging.getLogger(__name__)


class FlightDivergedError(InfeasibleError):
    """A simulated flight that left the plan by more than the divergence bound."""


@dataclass(frozen=True)
class SimulationConfig:
    """How flights are integrated.

    Attributes:
        rate_hz: Integration and control rate (RK4, zero-order hold on the rotor thrusts).
        check_feasibility: Refuse plans that exceed the vehicle's limits. Only tests that
            show what saturation does should switch this off.
        divergence_m: A flight further than this from its plan raises FlightDivergedError.
    """

    rate_hz: float = 500.0
    check_feasibility: bool = True
    divergence_m: float = 50.0

    def __post_init__(self) -> None:
        require(bool(np.isfinite(self.rate_hz) and 50 <= self.rate_hz <= 20000), 'rate_hz',
                self.rate_hz, 'in [50, 20000] Hz')
        require(bool(np.isfinite(self.divergence_m) and self.divergence_m > 0), 'divergence_m',
                self.divergence_m, 'a finite number > 0')

    @property
    def step_s(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class Flight:
    """One executed flight, sampled at the simulation rate (world frame, SI units).

    Attributes:
        t_s: [K] times from the start of the plan.
        position_world: [K, 3] m, centre of mass.
        velocity_world: [K, 3] m/s.
        quaternion_world_from_body: [K, 4] (x, y, z, w).
        angular_velocity_body: [K, 3] rad/s.
        rotor_thrusts_n: [K, 4] applied (after saturation), held from t_s[k] to t_s[k+1].
        rotor_commands_n: [K, 4] what the controller asked for before saturation.
        planned_position_world: [K, 3] m, the reference at the same times.
        planned_velocity_world: [K, 3] m/s.
    """

    t_s: FloatArray
    position_world: FloatArray
    velocity_world: FloatArray
    quaternion_world_from_body: FloatArray
    angular_velocity_body: FloatArray
    rotor_thrusts_n: FloatArray
    rotor_commands_n: FloatArray
    planned_position_world: FloatArray
    planned_velocity_world: FloatArray

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    @property
    def tracking_error_m(self) -> FloatArray:
        """[K] distance between executed and planned position."""
        return np.linalg.norm(self.position_world - self.planned_position_world, axis=1)

    @property
    def saturated(self) -> NDArray[np.bool_]:
        """[K] True where at least one rotor command was clipped."""
        return np.any(np.abs(self.rotor_commands_n - self.rotor_thrusts_n) > 1e-12, axis=1)

    @property
    def rotation(self) -> Rotation:
        """Attitudes as one scipy Rotation of length K (world from body)."""
        return Rotation.from_quat(self.quaternion_world_from_body)

    def position_at(self, t_s: FloatArray) -> FloatArray:
        """[T, 3] m: the flight at arbitrary times inside it (cubic Hermite on pos + vel).

        Raises:
            ValueError: If a time lies outside the simulated interval.
        """
        t_s = np.asarray(t_s, dtype=float)
        if t_s.size and (t_s.min() < self.t_s[0] - 1e-9 or t_s.max() > self.t_s[-1] + 1e-9):
            msg = (f'times [{t_s.min():.4f}, {t_s.max():.4f}] s outside the flight '
                   f'[{self.t_s[0]:.4f}, {self.t_s[-1]:.4f}] s')
            raise ValueError(msg)
        spline = CubicHermiteSpline(self.t_s, self.position_world, self.velocity_world, axis=0)
        return np.asarray(spline(np.clip(t_s, self.t_s[0], self.t_s[-1])))


def initial_state(flat: FlatOutputs, params: QuadrotorParams) -> FloatArray:
    """[13] state exactly on the reference at its first sample (attitude and rates by flatness).

    Uses the controller's own model (no drag) so that a flight starts with zero control error.
    """
    first = FlatOutputs(flat.t_s[:1], flat.position_world[:1], flat.velocity_world[:1],
                        flat.acceleration_world[:1], flat.jerk_world[:1], flat.yaw_rad[:1],
                        flat.yaw_rate_rad_s[:1])
    needs = flat_inputs(first, mass_kg=params.mass_kg, gravity_mps2=params.gravity_mps2)
    state = np.empty(STATE_SIZE)
    state[POSITION] = first.position_world[0]
    state[VELOCITY] = first.velocity_world[0]
    state[QUATERNION] = Rotation.from_matrix(needs.rotation_world_from_body[0]).as_quat()
    state[ANGULAR_VELOCITY] = needs.angular_velocity_body[0]
    return state


def _padded(values: list[FloatArray], length: int, *, hold: bool) -> FloatArray:
    """Stack [K_i, ...] arrays to [N, length, ...]: hold the last value, or pad with zeros."""
    out = np.zeros((len(values), length, *values[0].shape[1:]))
    for i, value in enumerate(values):
        out[i, :len(value)] = value
        if hold:
            out[i, len(value):] = value[-1]
    return out


def fly_flat_outputs(references: Sequence[FlatOutputs], *,
                     params: QuadrotorParams | None = None,
                     gains: ControllerGains | None = None,
                     config: SimulationConfig | None = None,
                     initial_states: FloatArray | None = None,
                     show_progress: bool = False) -> list[Flight]:
    """Fly references sampled at ``config.rate_hz`` (uniform steps), all in one batch.

    Args:
        references: N references; each ``t_s`` must step by exactly ``1 / rate_hz``.
        params: The vehicle (default :class:`QuadrotorParams`).
        gains: Controller gains (default :class:`ControllerGains`).
        config: Integration settings (default :class:`SimulationConfig`).
        initial_states: [N, 13] start states; default: exactly on each reference.
        show_progress: Show a tqdm bar over the integration steps.

    Raises:
        InfeasibleFlightError: If a reference exceeds the vehicle's limits (and
            ``config.check_feasibility``); names the reference, the time and the values.
        FlightDivergedError: If a flight leaves its reference by more than
            ``config.divergence_m``.
    """
    flights, _ = _fly_batch(references, params=params, gains=gains, config=config,
                            initial_states=initial_states, show_progress=show_progress,
                            raise_on_divergence=True)
    return flights


def _check_references(references: Sequence[FlatOutputs], params: QuadrotorParams,
                      config: SimulationConfig) -> None:
    """Refuse a reference not sampled at the simulation rate, or (``check_feasibility``) one
    the quadrotor cannot fly."""
    for index, reference in enumerate(references):
        steps = np.diff(reference.t_s)
        if steps.size and not np.allclose(steps, config.step_s, rtol=1e-6, atol=1e-9):
            msg = (f'reference {index} is not sampled at {config.rate_hz} Hz '
                   f'(steps {steps.min():.6g}..{steps.max():.6g} s)')
            raise ValueError(msg)
        if config.check_feasibility:
            feasibility = check_flight_feasibility(reference, params)
            if not feasibility.feasible:
                raise InfeasibleFlightError(feasibility, f'reference {index}')


def _padded_references(references: Sequence[FlatOutputs], total: int
                       ) -> tuple[FloatArray, ...]:
    """``(position [N, K, 3], velocity, acceleration, jerk, yaw [N, K], yaw_rate)`` of the
    references padded to ``total`` steps: position and yaw held, their derivatives zero."""
    return (_padded([r.position_world for r in references], total, hold=True),
            _padded([r.velocity_world for r in references], total, hold=False),
            _padded([r.acceleration_world for r in references], total, hold=False),
            _padded([r.jerk_world for r in references], total, hold=False),
            _padded([r.yaw_rad for r in references], total, hold=True),
            _padded([r.yaw_rate_rad_s for r in references], total, hold=False))


def _flight(reference: FlatOutputs, states: FloatArray, applied: FloatArray,
            commanded: FloatArray) -> Flight:
    """The flight of ``reference`` from its simulated ``states [n, STATE_SIZE]`` and rotor
    thrusts ``applied`` and ``commanded [n, 4]``."""
    return Flight(
        t_s=reference.t_s.copy(), position_world=states[:, POSITION].copy(),
        velocity_world=states[:, VELOCITY].copy(),
        quaternion_world_from_body=states[:, QUATERNION].copy(),
        angular_velocity_body=states[:, ANGULAR_VELOCITY].copy(),
        rotor_thrusts_n=applied.copy(), rotor_commands_n=commanded.copy(),
        planned_position_world=reference.position_world.copy(),
        planned_velocity_world=reference.velocity_world.copy())


def _fly_batch(references: Sequence[FlatOutputs], *, params: QuadrotorParams | None,
               gains: ControllerGains | None, config: SimulationConfig | None,
               initial_states: FloatArray | None, show_progress: bool,
               raise_on_divergence: bool) -> tuple[list[Flight], list[str | None]]:
    """:func:`fly_flat_outputs`; with ``raise_on_divergence=False`` a diverged flight does not
    stop the batch but gets a message in the second list (None for flights that stayed on
    their plan). Each flight is checked exactly as if it were flown alone."""
    params = params or QuadrotorParams()
    config = config or SimulationConfig()
    if not references:
        return [], []
    _check_references(references, params, config)
    controller = NestedPDController(params, gains)
    lengths = [len(r) for r in references]
    total = max(lengths)
    position, velocity, acceleration, jerk, yaw, yaw_rate = _padded_references(references,
                                                                              total)
    if initial_states is None:
        state = np.stack([initial_state(r, params) for r in references])
    else:
        state = np.array(initial_states, dtype=float).reshape(len(references), STATE_SIZE)
    count = len(references)
    states = np.empty((count, total, STATE_SIZE))
    applied = np.empty((count, total, 4))
    commanded = np.empty((count, total, 4))
    step_s = config.step_s
    diverged: list[str | None] = [None] * count
    lengths_array = np.asarray(lengths)
    # A diverged flight's state may overflow; it is reported, not used.
    with np.errstate(all='ignore' if not raise_on_divergence else 'warn'):
        for k in tqdm(range(total), desc='flying', unit='step', disable=not show_progress,
                      leave=False):
            setpoint = ControlReference(position[:, k], velocity[:, k],
                                        acceleration[:, k], jerk[:, k],
                                        yaw[:, k], yaw_rate[:, k])
            thrusts, commands = controller.rotor_thrusts(state, setpoint)
            states[:, k] = state
            applied[:, k] = thrusts
            commanded[:, k] = commands
            state = rk4_step(state, controller.mixer.wrench(thrusts), params, step_s)
            if k % 50 == 0:
                planned = position[:, min(k + 1, total - 1)]
                if raise_on_divergence:
                    _check_divergence(state, planned, k, config)
                else:
                    # Only flights still running at step k, as if each were flown alone.
                    _mark_divergence(state, planned, k, config, lengths_array > k, diverged)
    flights = []
    for i, reference in enumerate(references):
        n = lengths[i]
        flights.append(_flight(reference, states[i, :n], applied[i, :n], commanded[i, :n]))
        if raise_on_divergence:
            _check_divergence(states[i:i + 1, n - 1], reference.position_world[-1:], n - 1,
                              config, index=i)
        elif diverged[i] is None:
            one: list[str | None] = [None]
            _mark_divergence(states[i:i + 1, n - 1], reference.position_world[-1:], n - 1,
                             config, np.ones(1, dtype=bool), one)
            diverged[i] = one[0]
    return flights, diverged


def _mark_divergence(state: FloatArray, planned_world: FloatArray, step: int,
                     config: SimulationConfig, running: NDArray[np.bool_],
                     diverged: list[str | None]) -> None:
    """Record the first divergence of every running flight in ``diverged`` (see
    :func:`_check_divergence`)."""
    error = np.linalg.norm(state[:, POSITION] - planned_world, axis=1)
    bad = (~np.isfinite(error) | (error > config.divergence_m)) & running
    for i in np.flatnonzero(bad).tolist():
        if diverged[i] is None:
            diverged[i] = (f'flight diverged at step {step} (t={step * config.step_s:.3f} s): '
                           f'{error[i]:.3g} m from its plan')


def _check_divergence(state: FloatArray, planned_world: FloatArray, step: int,
                      config: SimulationConfig, *, index: int | None = None) -> None:
    error = np.linalg.norm(state[:, POSITION] - planned_world, axis=1)
    bad = ~np.isfinite(error) | (error > config.divergence_m)
    if np.any(bad):
        which = index if index is not None else int(np.argmax(bad))
        msg = (f'flight {which} diverged at step {step} (t={step * config.step_s:.3f} s): '
               f'{error[int(np.argmax(bad))]:.3g} m from its plan')
        raise FlightDivergedError(msg)


def sample_trajectory(trajectory: Any, config: SimulationConfig) -> FlatOutputs:
    """A FlatTrajectory's flat outputs at the simulation rate, one step past its end."""
    steps = int(np.ceil(float(trajectory.duration_s) * config.rate_hz - 1e-9)) + 1
    return flat_outputs_from_trajectory(trajectory,
                                        np.arange(steps + 1, dtype=np.float64) * config.step_s)


def fly_trajectories(trajectories: Sequence[Any], *, params: QuadrotorParams | None = None,
                     gains: ControllerGains | None = None,
                     config: SimulationConfig | None = None,
                     show_progress: bool = False) -> list[Flight]:
    """Fly ``uav_synth.mst.planning.FlatTrajectory`` plans (one batch); see fly_flat_outputs.

    Each flight covers ``[0, duration_s]`` and a step or two beyond (holding the final pose),
    so :meth:`Flight.position_at` can be asked for every time of the plan.
    """
    config = config or SimulationConfig()
    references = [sample_trajectory(t, config) for t in trajectories]
    return fly_flat_outputs(references, params=params, gains=gains, config=config,
                            show_progress=show_progress)


def fly_trajectory(trajectory: Any, **options: Any) -> Flight:
    """Fly one FlatTrajectory; keyword options as :func:`fly_trajectories`."""
    return fly_trajectories([trajectory], **options)[0]


def fly_pd(trajectory: Any, t_s: FloatArray, *, config: SimulationConfig | None = None
           ) -> tuple[FloatArray, FloatArray]:
    """One plan flown by :func:`fly_pd_batch` (the batch of one).

    Returns:
        ``(points_world [T, 3] m, yaw_rad [T])`` of the executed flight at ``t_s``.

    Raises:
        InfeasibleFlightError: If the plan exceeds the vehicle's limits (never flown).
        FlightDivergedError: If the flight leaves the plan.
    """
    result = fly_pd_batch([trajectory], [t_s], config=config)[0]
    if isinstance(result, InfeasibleError):
        raise result
    return result


def fly_pd_batch(trajectories: Sequence[Any], t_s: Sequence[FloatArray], *,
                 config: SimulationConfig | None = None
                 ) -> list[tuple[FloatArray, FloatArray] | InfeasibleError]:
    """The generator's ``pd`` flight model: fly many plans with the default vehicle in one
    batched simulation (the generator's chunks).

    Each plan is checked and flown on its own (its result does not depend on the others); an
    infeasible or diverged plan gets its error in place of a result instead of stopping the
    batch.

    Args:
        trajectories: N FlatTrajectory plans, each flown from its start.
        t_s: N arrays [T_i] of flight times at which to report each flight.
        config: Integration settings (default :class:`SimulationConfig`; the generator passes
            its chosen rate).

    Returns:
        Per plan ``(points_world [T_i, 3] m, yaw_rad [T_i])`` or the InfeasibleError.
    """
    config = config or SimulationConfig()
    params = QuadrotorParams()
    results: list[tuple[FloatArray, FloatArray] | InfeasibleError | None] = [None] * len(
        trajectories)
    references, flown = [], []
    for i, trajectory in enumerate(trajectories):
        reference = sample_trajectory(trajectory, config)
        if config.check_feasibility:
            feasibility = check_flight_feasibility(reference, params)
            if not feasibility.feasible:
                results[i] = InfeasibleFlightError(feasibility, 'reference 0')
                continue
        references.append(reference)
        flown.append(i)
    flights, diverged = _fly_batch(references, params=params, gains=None, config=config,
                                   initial_states=None, show_progress=False,
                                   raise_on_divergence=False)
    for i, flight, problem in zip(flown, flights, diverged, strict=True):
        if problem is not None:
            results[i] = FlightDivergedError(problem)
        else:
            results[i] = _flown_at(flight, trajectories[i], t_s[i])
    return [r for r in results if r is not None]


def _flown_at(flight: Flight, trajectory: Any, t_s: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Positions ``[T, 3]`` and yaw ``[T]`` of an executed flight at times ``t_s``."""
    points = flight.position_at(t_s)
    # Yaw of the executed attitude: heading of body x, sampled at the nearest step.
    steps = np.clip(np.rint(np.asarray(t_s) / (flight.t_s[1] - flight.t_s[0])).astype(int), 0,
                    len(flight.t_s) - 1)
    x_axes = flight.rotation[steps].apply([1.0, 0.0, 0.0])
    flown = np.arctan2(x_axes[:, 1], x_axes[:, 0])
    # The plan's yaw is continuous (may exceed pi); keep the flown yaw on the same branch.
    planned = np.asarray(trajectory.yaw.evaluate(np.asarray(t_s, dtype=float)),
                         dtype=float).reshape(-1)
    yaw = planned + (flown - planned + np.pi) % (2 * np.pi) - np.pi
    return points, yaw
