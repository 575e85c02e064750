"""Can the vehicle fly a plan? Thrust, tilt and body-rate limits checked on the flat outputs.

Checked before flying, from the plan alone (differential flatness gives the thrust, attitude
and rates a plan needs), so an infeasible plan is reported with the time and the required vs
available value and is never flown with saturated motors. The drag the model has is included
in the required thrust: the vehicle must overcome it even though its controller does not
model it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uav_synth.errors import InfeasibleError
from uav_synth.flight.flatness import FlatOutputs, flat_inputs
from uav_synth.flight.quadrotor import QuadrotorParams


@dataclass(frozen=True)
class LimitViolation:
    """The worst violation of one limit along a plan.

    Attributes:
        quantity: 'thrust', 'minimum thrust', 'tilt' or 'body rate'.
        time_s: When the plan needs the most (or, for minimum thrust, the least).
        required: What the plan needs there.
        available: The vehicle's limit.
        unit: Unit of ``required`` and ``available`` ('N', 'deg', 'rad/s').
    """

    quantity: str
    time_s: float
    required: float
    available: float
    unit: str

    def __str__(self) -> str:
        relation = 'at least' if self.quantity == 'minimum thrust' else 'at most'
        return (f'{self.quantity} at t={self.time_s:.3f} s: plan needs {self.required:.1f} '
                f'{self.unit}, vehicle allows {relation} {self.available:.1f} {self.unit}')


@dataclass(frozen=True)
class FlightFeasibility:
    """Result of :func:`check_flight_feasibility`.

    Attributes:
        violations: The worst violation of each limit that is exceeded (empty if feasible).
        max_thrust_n, max_tilt_rad, max_body_rate_rad_s: What the plan needs at most.
        min_thrust_n: What the plan needs at least.
    """

    violations: tuple[LimitViolation, ...]
    max_thrust_n: float
    min_thrust_n: float
    max_tilt_rad: float
    max_body_rate_rad_s: float

    @property
    def feasible(self) -> bool:
        return not self.violations

    def describe(self) -> str:
        """One line: 'feasible' or every violation."""
        if self.feasible:
            return 'feasible'
        return 'infeasible: ' + '; '.join(str(v) for v in self.violations)


class InfeasibleFlightError(InfeasibleError):
    """A plan that needs more thrust, tilt or body rate than the vehicle has."""

    def __init__(self, feasibility: FlightFeasibility, what: str = 'trajectory') -> None:
        self.feasibility = feasibility
        super().__init__(f'{what} cannot be flown: {feasibility.describe()}')


def thrust_limits_n(params: QuadrotorParams) -> tuple[float, float]:
    """(least, most) collective thrust a plan may use; the rest is kept for attitude control."""
    reserve = params.control_margin * params.max_collective_thrust_n
    return reserve, params.max_collective_thrust_n - reserve


def check_flight_feasibility(flat: FlatOutputs, params: QuadrotorParams) -> FlightFeasibility:
    """Check ``flat`` (sampled densely enough to catch its peaks) against ``params``' limits."""
    needs = flat_inputs(flat, mass_kg=params.mass_kg, gravity_mps2=params.gravity_mps2,
                        drag_coefficient_n_s_per_m=params.drag_coefficient_n_s_per_m)
    rate_xy = np.linalg.norm(needs.angular_velocity_body[:, :2], axis=1)
    least, most = thrust_limits_n(params)
    violations = []
    worst = int(np.argmax(needs.thrust_n))
    if needs.thrust_n[worst] > most:
        violations.append(LimitViolation('thrust', float(flat.t_s[worst]),
                                         float(needs.thrust_n[worst]), most, 'N'))
    lowest = int(np.argmin(needs.thrust_n))
    if needs.thrust_n[lowest] < least:
        violations.append(LimitViolation('minimum thrust', float(flat.t_s[lowest]),
                                         float(needs.thrust_n[lowest]), least, 'N'))
    worst = int(np.argmax(needs.tilt_rad))
    if needs.tilt_rad[worst] > params.max_tilt_rad:
        violations.append(LimitViolation('tilt', float(flat.t_s[worst]),
                                         float(np.rad2deg(needs.tilt_rad[worst])),
                                         float(np.rad2deg(params.max_tilt_rad)), 'deg'))
    worst = int(np.argmax(rate_xy))
    if rate_xy[worst] > params.max_body_rate_rad_s:
        violations.append(LimitViolation('body rate', float(flat.t_s[worst]),
                                         float(rate_xy[worst]), params.max_body_rate_rad_s,
                                         'rad/s'))
    return FlightFeasibility(tuple(violations), float(needs.thrust_n.max()),
                             float(needs.thrust_n.min()), float(needs.tilt_rad.max()),
                             float(rate_xy.max()))
