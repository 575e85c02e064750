"""Flat-output planning: minimum-snap position and minimum-acceleration yaw through waypoints.

:func:`plan_flat_trajectory` plans one problem with any option of
:func:`uav_synth.mst.qp.solve_min_derivative`; :func:`plan_flat_trajectories` plans B problems
of one shape in stacked numpy calls (equality constraints only, the elimination path).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uav_common.configuration import require
from uav_common.errors import ConfigError
from uav_synth.mst.derivatives import Derivative
from uav_synth.mst.elimination import (
    _solve_elimination_batch,
    elimination_exponents,
    time_powers,
)
from uav_synth.mst.polynomial import PiecewisePolynomial
from uav_synth.mst.problem import (
    UNDER_DETERMINED,
    Corridor,
    DerivativeBounds,
    _check_segment_times,
    _Pattern,
)
from uav_synth.mst.qp import _solve_pattern

Vector3 = tuple[float, float, float]


def _check_vector3(value: object, field: str) -> None:
    if value is None:
        return
    ok = (isinstance(value, tuple) and len(value) == 3
          and all(isinstance(x, int | float) and math.isfinite(x) for x in value))
    require(ok, field, value, 'None (free) or a tuple of 3 finite numbers')


@dataclass(frozen=True)
class BoundaryCondition:
    """Derivatives fixed at the first or last waypoint; None leaves a derivative free.

    The default is rest (hovering: velocity, acceleration, jerk and yaw rate zero). A track
    cut from a long continuous flight starts moving: fix its velocity (``moving``) or leave
    everything free (``free``).
    """

    velocity_mps: Vector3 | None = (0.0, 0.0, 0.0)
    acceleration_mps2: Vector3 | None = (0.0, 0.0, 0.0)
    jerk_mps3: Vector3 | None = (0.0, 0.0, 0.0)
    yaw_rate_radps: float | None = 0.0

    def __post_init__(self) -> None:
        for name in ('velocity_mps', 'acceleration_mps2', 'jerk_mps3'):
            value = getattr(self, name)
            if isinstance(value, list | np.ndarray):
                value = tuple(float(x) for x in value)
                object.__setattr__(self, name, value)
            _check_vector3(value, name)
        rate = self.yaw_rate_radps
        require(rate is None or (isinstance(rate, int | float) and math.isfinite(rate)),
                'yaw_rate_radps', rate, 'None (free) or a finite number')

    @classmethod
    def rest(cls) -> BoundaryCondition:
        return cls()

    @classmethod
    def free(cls) -> BoundaryCondition:
        return cls(None, None, None, None)

    @classmethod
    def moving(cls, velocity_mps: ArrayLike, *, acceleration_mps2: ArrayLike | None = None,
               jerk_mps3: ArrayLike | None = None, yaw_rate_radps: float | None = None
               ) -> BoundaryCondition:
        """Fixed velocity; the other derivatives free unless given."""

        def vec(value: ArrayLike | None) -> Vector3 | None:
            if value is None:
                return None
            x, y, z = (float(c) for c in np.asarray(value, dtype=np.float64).reshape(3))
            return (x, y, z)

        return cls(vec(velocity_mps), vec(acceleration_mps2), vec(jerk_mps3), yaw_rate_radps)

    def position_constraints(self) -> dict[int, Vector3]:
        found = {Derivative.VELOCITY: self.velocity_mps,
                 Derivative.ACCELERATION: self.acceleration_mps2,
                 Derivative.JERK: self.jerk_mps3}
        return {int(k): v for k, v in found.items() if v is not None}


REST = BoundaryCondition()


@dataclass(frozen=True, eq=False)
class FlatTrajectory:
    """The flat outputs of a quadrotor: position (min snap) and yaw (min acceleration).

    Attributes:
        position: D=3 piecewise polynomial, world frame, m.
        yaw: D=1 piecewise polynomial, rad (unwrapped: may leave [-pi, pi]).
    """

    position: PiecewisePolynomial
    yaw: PiecewisePolynomial

    @property
    def duration_s(self) -> float:
        return self.position.duration_s

    @property
    def segment_times_s(self) -> NDArray[np.float64]:
        return self.position.segment_times_s

    def scaled_in_time(self, factor: float) -> FlatTrajectory:
        """The same path flown ``factor`` times slower (exact; see PiecewisePolynomial)."""
        return FlatTrajectory(self.position.scaled_in_time(factor),
                              self.yaw.scaled_in_time(factor))


@dataclass(frozen=True, eq=False)
class FlatTrajectoryBatch:
    """B flat trajectories with the same number of segments (see plan_flat_trajectories).

    Attributes:
        position_coefficients: [B, S, 8, 3] (degree 7, world frame, m; polynomial storage).
        yaw_coefficients: [B, S, 4, 1] (degree 3, rad).
        segment_times_s: [B, S].
        solved: [B] bool; False where the reduced problem was not positive definite (the
            per-candidate :func:`plan_flat_trajectory` raises ConfigError there).
    """

    position_coefficients: NDArray[np.float64]
    yaw_coefficients: NDArray[np.float64]
    segment_times_s: NDArray[np.float64]
    solved: NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.segment_times_s.shape[0])

    def trajectory(self, index: int) -> FlatTrajectory:
        """Trajectory ``index`` as a :class:`FlatTrajectory`."""
        times = self.segment_times_s[index]
        return FlatTrajectory(
            PiecewisePolynomial._trusted(self.position_coefficients[index], times),
            PiecewisePolynomial._trusted(self.yaw_coefficients[index], times))


# ---------------------------------------------------------------------------------------------
# Vertex patterns of the flat outputs (shared by the batched and the general planner)


def _position_pattern(points: NDArray[np.float64], start: BoundaryCondition,
                      end: BoundaryCondition, orders: int
                      ) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """(fixed [M, orders], values [B, M, orders, 3]) for waypoints ``points [B, M, 3]`` m."""
    count, m = points.shape[:2]
    fixed = np.zeros((m, orders), dtype=bool)
    values = np.zeros((count, m, orders, 3))
    fixed[:, 0] = True
    values[:, :, 0] = points
    for vertex, condition in ((0, start), (m - 1, end)):
        for order, value in condition.position_constraints().items():
            fixed[vertex, order] = True
            values[:, vertex, order] = value
    return fixed, values


def _yaw_pattern(angles: NDArray[np.float64], start: BoundaryCondition, end: BoundaryCondition,
                 orders: int) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """(fixed [M, orders], values [B, M, orders, 1]) for yaw ``angles [B, M]`` rad."""
    count, m = angles.shape
    fixed = np.zeros((m, orders), dtype=bool)
    values = np.zeros((count, m, orders, 1))
    fixed[:, 0] = True
    values[:, :, 0, 0] = angles
    # Unwrapped so that a waypoint at +179 deg after one at -179 deg turns 2 deg, not 358
    # (np.unwrap, without its generality and overhead in the hot path).
    values[:, 1:, 0, 0] -= (2.0 * math.pi) * np.cumsum(
        np.round(np.diff(angles, axis=1) / (2.0 * math.pi)), axis=1)
    for vertex, condition in ((0, start), (m - 1, end)):
        if condition.yaw_rate_radps is not None:
            fixed[vertex, 1] = True
            values[:, vertex, 1, 0] = condition.yaw_rate_radps
    return fixed, values


# ---------------------------------------------------------------------------------------------
# Planners


def _checked_problems(waypoints_world: ArrayLike, segment_times_s: ArrayLike
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(points [B, M, 3], times [B, M-1])`` as float arrays, refused unless well formed."""
    points = np.asarray(waypoints_world, dtype=np.float64)
    times = np.asarray(segment_times_s, dtype=np.float64)
    if points.ndim != 3 or points.shape[2] != 3 or points.shape[1] < 2:
        msg = f'waypoints_world must have shape [B, M >= 2, 3], got {points.shape}'
        raise ConfigError(msg)
    count, m = points.shape[:2]
    if times.shape != (count, m - 1):
        msg = f'segment_times_s must have shape {(count, m - 1)}, got {times.shape}'
        raise ConfigError(msg)
    if not (np.isfinite(points).all() and np.isfinite(times).all() and (times > 0).all()):
        msg = 'waypoints_world and segment_times_s must be finite, segment times > 0'
        raise ConfigError(msg)
    return points, times


def _boundary_velocities(override: ArrayLike, condition: BoundaryCondition, name: str,
                         count: int) -> NDArray[np.float64]:
    """``[count, 3]`` per-problem velocities replacing ``condition``'s fixed one."""
    if condition.velocity_mps is None:
        msg = f'{name}_velocity_mps given but {name} leaves the velocity free'
        raise ConfigError(msg)
    velocity = np.asarray(override, dtype=np.float64)
    if velocity.shape != (count, 3) or not np.isfinite(velocity).all():
        msg = f'{name}_velocity_mps must be finite with shape {(count, 3)}'
        raise ConfigError(msg)
    return velocity


def plan_flat_trajectories(waypoints_world: ArrayLike, segment_times_s: ArrayLike, *,
                           yaw_rad: ArrayLike | None = None, start: BoundaryCondition = REST,
                           end: BoundaryCondition = REST,
                           start_velocity_mps: ArrayLike | None = None,
                           end_velocity_mps: ArrayLike | None = None) -> FlatTrajectoryBatch:
    """Minimum-snap flat outputs for B problems of one shape, in stacked numpy calls.

    Minimum snap (degree 7) position and minimum acceleration (degree 3) yaw, equality
    constraints only (the elimination path). A problem's result depends only on its own
    numbers, not on the rest of the batch; :func:`plan_flat_trajectory` is its B = 1 call.

    Args:
        waypoints_world: [B, M >= 2, 3] m.
        segment_times_s: [B, M-1] s, > 0.
        yaw_rad: [B, M] rad, or None for yaw 0.
        start: Which derivatives are fixed at the first waypoint, and their values (shared).
        end: Same for the last waypoint.
        start_velocity_mps: [B, 3] per-problem start velocities, replacing
            ``start.velocity_mps`` (which must then be fixed, i.e. not None).
        end_velocity_mps: Same for the end.

    Raises:
        ConfigError: Malformed shapes, non-finite values or non-positive times.
    """
    points, times = _checked_problems(waypoints_world, segment_times_s)
    count, m = points.shape[:2]
    k = int(Derivative.SNAP)
    fixed, values = _position_pattern(points, start, end, k)
    for vertex, condition, override, name in ((0, start, start_velocity_mps, 'start'),
                                              (m - 1, end, end_velocity_mps, 'end')):
        if override is not None:
            values[:, vertex, Derivative.VELOCITY] = _boundary_velocities(
                override, condition, name, count)
    yaw_k = int(Derivative.ACCELERATION)
    # The yaw solve's powers of the segment times are a subset of the position solve's.
    powers = time_powers(times, elimination_exponents(k) + elimination_exponents(yaw_k))
    position, solved = _solve_elimination_batch(fixed, values, times, k, powers=powers)

    if yaw_rad is None:
        yaw = np.zeros((count, m - 1, 2 * yaw_k, 1))
    else:
        angles = np.asarray(yaw_rad, dtype=np.float64)
        if angles.shape != (count, m) or not np.isfinite(angles).all():
            msg = f'yaw_rad must be finite with shape {(count, m)}, got {angles.shape}'
            raise ConfigError(msg)
        yaw_fixed, yaw_values = _yaw_pattern(angles, start, end, yaw_k)
        yaw, yaw_solved = _solve_elimination_batch(yaw_fixed, yaw_values, times, yaw_k,
                                                   powers=powers)
        solved &= yaw_solved
    return FlatTrajectoryBatch(position, yaw, times, solved)


def waypoint_array(waypoints_world: ArrayLike, *, dims: int | None = 3) -> NDArray[np.float64]:
    """The waypoints as [M >= 2, dims] finite float64 (any width for ``dims`` None), or
    ConfigError naming the bad row."""
    try:
        points = np.asarray(waypoints_world, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        msg = f'waypoints_world must be numeric: {exc}'
        raise ConfigError(msg) from exc
    if points.ndim != 2 or points.shape[0] < 2 or dims not in (None, points.shape[1]):
        msg = f'waypoints_world must have shape [M >= 2, {dims or "D"}], got {points.shape}'
        raise ConfigError(msg)
    if not np.isfinite(points).all():
        row = int(np.flatnonzero(~np.isfinite(points).all(axis=1))[0])
        msg = f'waypoints_world[{row}]={points[row].tolist()!r} is invalid: must be finite'
        raise ConfigError(msg)
    return points


def _check_yaw(yaw_rad: ArrayLike, m: int) -> NDArray[np.float64]:
    """The yaw angles as [M] finite float64 rad, or ConfigError."""
    try:
        angles = np.asarray(yaw_rad, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        msg = f'yaw_rad must be numeric: {exc}'
        raise ConfigError(msg) from exc
    if angles.size != m or not np.isfinite(angles).all():
        msg = f'yaw_rad must hold {m} finite angles (one per waypoint), got {angles!r}'
        raise ConfigError(msg)
    return angles


def plan_flat_trajectory(waypoints_world: ArrayLike, segment_times_s: ArrayLike, *,
                         yaw_rad: ArrayLike | None = None, start: BoundaryCondition = REST,
                         end: BoundaryCondition = REST, corridors: Sequence[Corridor] = (),
                         bounds: DerivativeBounds | None = None, solver: str | None = None,
                         degree: int = 7, yaw_degree: int = 3) -> FlatTrajectory:
    """A minimum-snap position and minimum-acceleration yaw trajectory through waypoints.

    With equality constraints only at the default degrees this is the B = 1 call of
    :func:`plan_flat_trajectories`; corridors, bounds, an explicit solver or other degrees go
    through :func:`uav_synth.mst.qp.solve_min_derivative`'s general paths.

    Args:
        waypoints_world: [M >= 2, 3] m, world frame; passed at the breakpoints.
        segment_times_s: [M-1] s, > 0 (see :func:`uav_synth.mst.timing.allocate_segment_times`).
        yaw_rad: [M] yaw at every waypoint (unwrapped before planning), or None for yaw 0.
        start: Derivatives fixed at the first waypoint (default: rest).
        end: Derivatives fixed at the last waypoint (default: rest).
        corridors: Optional corridor constraints on the position.
        bounds: Optional per-axis velocity/acceleration bounds on the position.
        solver: qpsolvers solver for the position QP (default 'clarabel' when needed).
        degree: Position polynomial degree (7: min snap, k_r = 4).
        yaw_degree: Yaw polynomial degree (3: min acceleration, k_psi = 2).

    Raises:
        ConfigError, InfeasibleError, SolverError: as :func:`solve_min_derivative`.
    """
    points = waypoint_array(waypoints_world)
    m = points.shape[0]
    times = _check_segment_times(segment_times_s, m - 1)
    require(isinstance(degree, int) and degree >= 1, 'degree', degree, 'an int >= 1')
    angles = None if yaw_rad is None else _check_yaw(yaw_rad, m)
    if angles is not None:
        require(isinstance(yaw_degree, int) and yaw_degree >= 2, 'yaw_degree', yaw_degree,
                'an int >= 2')
    inequalities = bool(corridors) or (bounds is not None and bool(bounds.by_order()))
    if not inequalities and solver is None and degree == 7 and yaw_degree == 3:
        batch = plan_flat_trajectories(points[None], times[None],
                                       yaw_rad=None if angles is None else angles[None],
                                       start=start, end=end)
        if not batch.solved[0]:
            raise ConfigError(UNDER_DETERMINED)
        return batch.trajectory(0)

    fixed, values = _position_pattern(points[None], start, end, degree + 1)
    position = _solve_pattern(_Pattern(fixed, values[0]), times,
                              cost_derivative=Derivative.SNAP, degree=degree, continuity=None,
                              corridors=corridors, bounds=bounds, solver=solver, method='auto')
    if angles is None:
        yaw = np.zeros((m - 1, yaw_degree + 1, 1))
    else:
        yaw_fixed, yaw_values = _yaw_pattern(angles[None], start, end, yaw_degree + 1)
        yaw = _solve_pattern(_Pattern(yaw_fixed, yaw_values[0]), times,
                             cost_derivative=Derivative.ACCELERATION, degree=yaw_degree,
                             continuity=None, corridors=(), bounds=None, solver=None,
                             method='auto')
    return FlatTrajectory(PiecewisePolynomial._trusted(position, times),
                          PiecewisePolynomial._trusted(yaw, times))
