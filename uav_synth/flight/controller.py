"""Nested PD controller (Michael et al. 2010) with SO(3) attitude error (Mellinger-Kumar 2011).

Outer loop (position): the desired collective force is a PD law on position and velocity
error plus the feed-forward ``m (r''_ref + g e3)`` of the flat outputs. Its direction and the
reference yaw give the desired attitude; its projection on the current body z is the thrust.
Inner loop (attitude): a PD law on the geometric attitude error
``e_R = vee(R_des^T R - R^T R_des) / 2`` and on the rate error against the feed-forward body
rates from the jerk, plus gyroscopic compensation ``ω × J ω``. The mixer then turns thrust and
moments into four rotor thrusts, each clipped to ``[0, f_max]`` (no silent re-allocation: the
clipping is recorded so a caller sees when the vehicle was saturated).

Gains are given as natural frequencies and damping ratios and scaled by the mass and inertia,
so one set of gains suits vehicles of different size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uav_common.configuration import require
from uav_synth.flight.flatness import body_rates, desired_axes
from uav_synth.flight.quadrotor import (
    ANGULAR_VELOCITY,
    POSITION,
    QUATERNION,
    VELOCITY,
    Mixer,
    QuadrotorParams,
    cross,
    rotation_matrices,
)

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ControllerGains:
    """PD gains as second-order responses: K_p = m ω², K_d = 2 ζ m ω (and J for attitude).

    The attitude loop must be several times faster than the position loop for the nesting to
    hold (Michael et al. 2010 run it at 1 kHz on board against 100 Hz for position).
    """

    position_natural_frequency_rad_s: float = 4.0
    position_damping_ratio: float = 1.0
    attitude_natural_frequency_rad_s: float = 25.0
    attitude_damping_ratio: float = 1.0

    def __post_init__(self) -> None:
        for name in ('position_natural_frequency_rad_s', 'position_damping_ratio',
                     'attitude_natural_frequency_rad_s', 'attitude_damping_ratio'):
            value = getattr(self, name)
            require(bool(np.isfinite(value) and value > 0), name, value, 'a finite number > 0')
        require(self.attitude_natural_frequency_rad_s >= 3 * self.position_natural_frequency_rad_s,
                'attitude_natural_frequency_rad_s', self.attitude_natural_frequency_rad_s,
                'at least 3x position_natural_frequency_rad_s '
                f'({self.position_natural_frequency_rad_s}) for the nested loops to separate')


@dataclass(frozen=True)
class ControlReference:
    """The reference of one control step for N vehicles (world frame, SI units).

    Attributes:
        position_world, velocity_world, acceleration_world, jerk_world: [N, 3].
        yaw_rad, yaw_rate_rad_s: [N].
    """

    position_world: FloatArray
    velocity_world: FloatArray
    acceleration_world: FloatArray
    jerk_world: FloatArray
    yaw_rad: FloatArray
    yaw_rate_rad_s: FloatArray


def _vee_of_skew_part(matrix: FloatArray) -> FloatArray:
    """vee((A - A^T) / 2) for A [N, 3, 3]: the axial vector of its skew-symmetric part."""
    return 0.5 * np.stack([matrix[:, 2, 1] - matrix[:, 1, 2],
                           matrix[:, 0, 2] - matrix[:, 2, 0],
                           matrix[:, 1, 0] - matrix[:, 0, 1]], axis=1)


class NestedPDController:
    """The controller for a batch of vehicles sharing one parameter set."""

    def __init__(self, params: QuadrotorParams, gains: ControllerGains | None = None) -> None:
        self.params = params
        self.gains = gains or ControllerGains()
        self.mixer = Mixer(params)
        g = self.gains
        self.kp = params.mass_kg * g.position_natural_frequency_rad_s ** 2  # N/m
        self.kd = (2 * g.position_damping_ratio * params.mass_kg
                   * g.position_natural_frequency_rad_s)  # N s/m
        self.k_rotation = params.inertia * g.attitude_natural_frequency_rad_s ** 2  # [3] N m/rad
        self.k_rate = (2 * g.attitude_damping_ratio * params.inertia
                       * g.attitude_natural_frequency_rad_s)  # [3] N m s/rad

    def wrench(self, state: FloatArray, reference: ControlReference) -> FloatArray:
        """Commanded (collective thrust N, body moments N m) [N, 4] before motor saturation."""
        params = self.params
        rotation = rotation_matrices(state[:, QUATERNION])  # [N, 3, 3] world from body
        omega = state[:, ANGULAR_VELOCITY]  # [N, 3] rad/s body
        error_p = state[:, POSITION] - reference.position_world
        error_v = state[:, VELOCITY] - reference.velocity_world
        feed_forward = params.mass_kg * reference.acceleration_world
        feed_forward[:, 2] += params.weight_n
        force = feed_forward - self.kp * error_p - self.kd * error_v  # [N, 3] world
        thrust = np.einsum('ij,ij->i', force, rotation[:, :, 2])
        rotation_des = desired_axes(force, reference.yaw_rad)
        rates_des = body_rates(rotation_des, np.linalg.norm(feed_forward, axis=1),
                               reference.jerk_world, reference.yaw_rate_rad_s, params.mass_kg)
        error_r = _vee_of_skew_part(np.einsum('nji,njk->nik', rotation_des, rotation))
        relative = np.einsum('nji,njk->nik', rotation, rotation_des)  # body from desired body
        error_w = omega - np.einsum('nij,nj->ni', relative, rates_des)
        moments = (-self.k_rotation * error_r - self.k_rate * error_w
                   + cross(omega, omega * params.inertia))
        return np.concatenate([thrust[:, None], moments], axis=1)

    def rotor_thrusts(self, state: FloatArray,
                      reference: ControlReference) -> tuple[FloatArray, FloatArray]:
        """``(clipped [N, 4] N, unclipped [N, 4] N)`` rotor thrusts for this control step."""
        return self.mixer.rotor_thrusts(self.wrench(state, reference))
