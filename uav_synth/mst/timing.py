"""Segment time allocation and the dynamic feasibility of a planned flat trajectory.

Allocation is the paper's initial solution: Euclidean distance between consecutive waypoints
over a constant speed. Feasibility is checked on samples of the trajectory: speed,
acceleration, thrust per unit mass ``|a + g e_z|`` and tilt (the angle between that thrust
vector and ``e_z``, world frame, z up). Scaling every segment time by ``alpha`` flies the same
path ``alpha`` times slower (velocity / alpha, acceleration / alpha^2); with the per-segment
unit-time storage this is exact and the rescaled minimum-snap trajectory is again optimal for
its rest boundary conditions, so :func:`rescale_to_limits` needs no re-solve.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uav_common.configuration import require
from uav_common.errors import ConfigError
from uav_synth.errors import InfeasibleError
from uav_synth.mst.derivatives import Derivative
from uav_synth.mst.planning import FlatTrajectory, waypoint_array
from uav_synth.mst.polynomial import PiecewisePolynomial

logger = logging.getLogger(__name__)

STANDARD_GRAVITY_MPS2 = 9.80665


def allocate_segment_times(waypoints_world: ArrayLike, speed_mps: float, *,
                           min_segment_time_s: float = 0.0) -> NDArray[np.float64]:
    """Segment times [M-1] s: distance between consecutive waypoints / ``speed_mps``.

    Args:
        waypoints_world: [M >= 2, D] m.
        speed_mps: Constant speed along the straight-line initial solution, > 0.
        min_segment_time_s: Lower bound on every segment time (0: none).

    Raises:
        ConfigError: Fewer than two waypoints, non-finite values, a non-positive speed, or
            repeated consecutive waypoints (a zero-length segment has no time).
    """
    points = waypoint_array(waypoints_world, dims=None)
    require(math.isfinite(speed_mps) and speed_mps > 0, 'speed_mps', speed_mps,
            'finite and > 0')
    require(math.isfinite(min_segment_time_s) and min_segment_time_s >= 0,
            'min_segment_time_s', min_segment_time_s, 'finite and >= 0')
    distances = np.linalg.norm(np.diff(points, axis=0), axis=1)  # [M-1] m
    if np.any(distances <= 0):
        i = int(np.flatnonzero(distances <= 0)[0])
        msg = (f'waypoints_world[{i}] and waypoints_world[{i + 1}] are the same point '
               f'{points[i].tolist()!r}: a zero-length segment has no segment time')
        raise ConfigError(msg)
    return np.maximum(distances / speed_mps, min_segment_time_s)


@dataclass(frozen=True)
class VehicleLimits:
    """What the vehicle can fly; None disables a check.

    Attributes:
        max_speed_mps: Bound on |v|.
        max_acceleration_mps2: Bound on |a| (kinematic, without gravity).
        max_thrust_per_mass_mps2: Bound on |a + g e_z| (collective thrust over mass); must
            exceed gravity, or hovering is impossible.
        min_thrust_per_mass_mps2: Lower bound on |a + g e_z| (rotors cannot pull), below g.
        max_tilt_rad: Bound on the angle between the thrust vector and e_z, in (0, pi).
        gravity_mps2: g.
    """

    max_speed_mps: float | None = 15.0
    max_acceleration_mps2: float | None = 10.0
    max_thrust_per_mass_mps2: float | None = 2.0 * STANDARD_GRAVITY_MPS2
    min_thrust_per_mass_mps2: float | None = 0.0
    max_tilt_rad: float | None = math.radians(45.0)
    gravity_mps2: float = STANDARD_GRAVITY_MPS2

    def __post_init__(self) -> None:
        require(math.isfinite(self.gravity_mps2) and self.gravity_mps2 > 0, 'gravity_mps2',
                self.gravity_mps2, 'finite and > 0')
        for name in ('max_speed_mps', 'max_acceleration_mps2'):
            value = getattr(self, name)
            require(value is None or (math.isfinite(value) and value > 0), name, value,
                    'None or finite and > 0')
        high = self.max_thrust_per_mass_mps2
        require(high is None or (math.isfinite(high) and high > self.gravity_mps2),
                'max_thrust_per_mass_mps2', high,
                f'None or finite and > gravity_mps2={self.gravity_mps2} (else it cannot hover)')
        low = self.min_thrust_per_mass_mps2
        require(low is None or (math.isfinite(low) and 0 <= low < self.gravity_mps2),
                'min_thrust_per_mass_mps2', low, f'None or in [0, {self.gravity_mps2})')
        tilt = self.max_tilt_rad
        require(tilt is None or (math.isfinite(tilt) and 0 < tilt < math.pi), 'max_tilt_rad',
                tilt, 'None or in (0, pi)')


@dataclass(frozen=True)
class FeasibilityReport:
    """Extremes of a trajectory over its samples, and which limits they break."""

    max_speed_mps: float
    max_acceleration_mps2: float
    max_thrust_per_mass_mps2: float
    min_thrust_per_mass_mps2: float
    max_tilt_rad: float
    violations: tuple[str, ...]

    @property
    def feasible(self) -> bool:
        return not self.violations


def _position(trajectory: FlatTrajectory | PiecewisePolynomial) -> PiecewisePolynomial:
    position = trajectory.position if isinstance(trajectory, FlatTrajectory) else trajectory
    if position.dimension != 3:
        msg = f'feasibility needs a 3-D position trajectory, got dimension {position.dimension}'
        raise ConfigError(msg)
    return position


def _sample_times(position: PiecewisePolynomial, samples_per_segment: int
                  ) -> NDArray[np.float64]:
    require(isinstance(samples_per_segment, int) and samples_per_segment >= 2,
            'samples_per_segment', samples_per_segment, 'an int >= 2')
    tau = np.linspace(0.0, 1.0, samples_per_segment)
    t = position.breakpoints_s[:-1, None] + position.segment_times_s[:, None] * tau
    return t.reshape(-1)


def _extremes(velocity: NDArray[np.float64], acceleration: NDArray[np.float64],
              limits: VehicleLimits, scale: float) -> FeasibilityReport:
    """Report for the trajectory slowed down by ``scale`` (v / scale, a / scale^2)."""
    v = velocity / scale
    a = acceleration / scale**2
    thrust = a.copy()
    thrust[:, 2] += limits.gravity_mps2  # [T, 3] m/s^2, world frame
    thrust_norm = np.linalg.norm(thrust, axis=1)
    cos_tilt = np.clip(thrust[:, 2] / np.maximum(thrust_norm, 1e-300), -1.0, 1.0)
    report = dict(max_speed_mps=float(np.linalg.norm(v, axis=1).max()),
                  max_acceleration_mps2=float(np.linalg.norm(a, axis=1).max()),
                  max_thrust_per_mass_mps2=float(thrust_norm.max()),
                  min_thrust_per_mass_mps2=float(thrust_norm.min()),
                  max_tilt_rad=float(np.arccos(cos_tilt).max()))
    violations = []
    checks = (('max_speed_mps', limits.max_speed_mps, 1),
              ('max_acceleration_mps2', limits.max_acceleration_mps2, 1),
              ('max_thrust_per_mass_mps2', limits.max_thrust_per_mass_mps2, 1),
              ('min_thrust_per_mass_mps2', limits.min_thrust_per_mass_mps2, -1),
              ('max_tilt_rad', limits.max_tilt_rad, 1))
    for name, limit, sign in checks:
        if limit is not None and sign * (report[name] - limit) > 0:
            violations.append(f'{name} '
                              f'{report[name]:.4g} {">" if sign > 0 else "<"} {limit:.4g}')
    return FeasibilityReport(**report, violations=tuple(violations))


def check_feasibility(trajectory: FlatTrajectory | PiecewisePolynomial, limits: VehicleLimits,
                      *, samples_per_segment: int = 50) -> FeasibilityReport:
    """Sampled maxima of speed, acceleration, thrust per mass and tilt against ``limits``."""
    position = _position(trajectory)
    t = _sample_times(position, samples_per_segment)
    return _extremes(position.evaluate(t, Derivative.VELOCITY),
                     position.evaluate(t, Derivative.ACCELERATION), limits, 1.0)


def rescale_to_limits(trajectory: FlatTrajectory, limits: VehicleLimits, *,
                      samples_per_segment: int = 50, max_factor: float = 100.0,
                      tolerance: float = 1e-3) -> tuple[FlatTrajectory, float]:
    """Slow ``trajectory`` down just enough to meet ``limits``: (trajectory, alpha >= 1).

    Speed and acceleration give alpha in closed form (|v| / alpha, |a| / alpha^2); thrust and
    tilt approach hover (g e_z) as alpha grows, and alpha is found by bisection to a relative
    ``tolerance`` (erring on the feasible side). A trajectory already within limits is
    returned unchanged with alpha = 1. Boundary derivatives scale too (a fixed start velocity
    becomes v / alpha): re-plan instead if they must be kept.

    Raises:
        InfeasibleError: If even ``max_factor`` times slower violates the limits.
    """
    position = _position(trajectory)
    t = _sample_times(position, samples_per_segment)
    v = position.evaluate(t, Derivative.VELOCITY)
    a = position.evaluate(t, Derivative.ACCELERATION)
    if _extremes(v, a, limits, 1.0).feasible:
        return trajectory, 1.0
    alpha = 1.0
    if limits.max_speed_mps is not None:
        alpha = max(alpha, float(np.linalg.norm(v, axis=1).max()) / limits.max_speed_mps)
    if limits.max_acceleration_mps2 is not None:
        alpha = max(alpha, math.sqrt(float(np.linalg.norm(a, axis=1).max())
                                     / limits.max_acceleration_mps2))
    alpha *= 1.0 + 1e-9  # the closed form sits exactly on the limit
    if alpha > max_factor or not _extremes(v, a, limits, max_factor).feasible:
        report = _extremes(v, a, limits, max_factor)
        msg = (f'trajectory stays infeasible even {max_factor:g} times slower: '
               f'{"; ".join(report.violations) or "speed/acceleration bound"}')
        raise InfeasibleError(msg)
    if not _extremes(v, a, limits, alpha).feasible:
        low, high = alpha, max_factor
        while high / low > 1.0 + tolerance:
            middle = math.sqrt(low * high)
            if _extremes(v, a, limits, middle).feasible:
                high = middle
            else:
                low = middle
        alpha = high
    logger.debug('rescaled trajectory by alpha=%.4f to meet %s', alpha, limits)
    return trajectory.scaled_in_time(alpha), alpha
