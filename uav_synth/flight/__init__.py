"""Simulated flight: a quadrotor model and a nested PD controller flying the planned MSTs.

``quadrotor`` (rigid body, motor mixing and saturation), ``flatness`` (flat outputs to thrust,
attitude and rates), ``feasibility`` (limits checked on a plan before it is flown),
``controller`` (Michael et al. 2010 / Mellinger-Kumar 2011), ``simulate`` (batched RK4
flights) and ``report`` (the tracking-error report of ``uav-synth flight-report``).
"""

from uav_synth.flight.controller import ControllerGains, NestedPDController
from uav_synth.flight.feasibility import (
    FlightFeasibility,
    InfeasibleFlightError,
    LimitViolation,
    check_flight_feasibility,
)
from uav_synth.flight.flatness import FlatOutputs, flat_outputs_from_trajectory
from uav_synth.flight.quadrotor import Mixer, QuadrotorParams
from uav_synth.flight.simulate import (
    Flight,
    FlightDivergedError,
    SimulationConfig,
    fly_flat_outputs,
    fly_pd,
    fly_pd_batch,
    fly_trajectories,
    fly_trajectory,
)

__all__ = [
    'ControllerGains',
    'FlatOutputs',
    'Flight',
    'FlightDivergedError',
    'FlightFeasibility',
    'InfeasibleFlightError',
    'LimitViolation',
    'Mixer',
    'NestedPDController',
    'QuadrotorParams',
    'SimulationConfig',
    'check_flight_feasibility',
    'flat_outputs_from_trajectory',
    'fly_flat_outputs',
    'fly_pd',
    'fly_pd_batch',
    'fly_trajectories',
    'fly_trajectory',
]
