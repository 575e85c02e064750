"""Rigid-body quadrotor model: parameters, motor mixing with per-rotor saturation, dynamics.

State layout (one row per vehicle, so many flights integrate at once)::

    state [N, 13] = position_world [0:3] m, velocity_world [3:6] m/s,
                    quaternion_world_from_body [6:10] (x, y, z, w; scipy's scalar-last order),
                    angular_velocity_body [10:13] rad/s

Body frame: x forward (towards rotor 1), y left (towards rotor 2), z up along the collective
thrust. Rotors sit in a plus configuration: 1 at +x, 2 at +y, 3 at -x, 4 at -y; rotors 1 and 3
spin the other way from 2 and 4, so their drag torques about body z have opposite signs
(the mixing of Michael et al. 2010, eq. 3, in this frame).

Default values are an AscTec Hummingbird, the vehicle of Michael et al. 2010's GRASP testbed:
mass 0.5 kg, arm 0.17 m, inertia diag(3.65e-3, 3.68e-3, 7.03e-3) kg m^2 and the rotor
drag-torque to thrust ratio 1.36e-7 / 5.57e-6 = 0.0244 m, all as in RotorPy's ``hummingbird``
parameter set. The rotor thrust limit is lowered to 3.1 N so that the thrust-to-weight ratio
is about 2.5 (a small, not acrobatic, quadrotor), and a linear drag of 0.05 N s/m, which the
controller does not know about, makes executed flights differ slightly from their plans.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uav_common.configuration import require

FloatArray = NDArray[np.float64]

STATE_SIZE = 13
POSITION = slice(0, 3)
VELOCITY = slice(3, 6)
QUATERNION = slice(6, 10)
ANGULAR_VELOCITY = slice(10, 13)


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical parameters of a plus-configuration quadrotor (SI units).

    Attributes:
        mass_kg: Total mass.
        inertia_kgm2: Diagonal of the body-frame inertia tensor (Ixx, Iyy, Izz).
        arm_length_m: Distance from the centre of mass to each rotor axis.
        max_rotor_thrust_n: Upper limit of each rotor's thrust; the lower limit is 0.
        yaw_moment_per_thrust_m: Rotor drag torque per newton of thrust (k_m / k_f).
        drag_coefficient_n_s_per_m: Linear aerodynamic drag, world frame, unknown to the
            controller (the reason executed flights deviate from the plan).
        max_tilt_rad: Largest angle between body z and world z a plan may ask for.
        max_body_rate_rad_s: Largest roll/pitch rate a plan may ask for.
        control_margin: Fraction of the total rotor thrust kept in reserve for attitude
            control; a plan may use at most ``(1 - control_margin) * 4 * max_rotor_thrust_n``.
        gravity_mps2: Gravitational acceleration (world -z).
    """

    mass_kg: float = 0.5
    inertia_kgm2: tuple[float, float, float] = (3.65e-3, 3.68e-3, 7.03e-3)
    arm_length_m: float = 0.17
    max_rotor_thrust_n: float = 3.1
    yaw_moment_per_thrust_m: float = 0.0244
    drag_coefficient_n_s_per_m: float = 0.05
    max_tilt_rad: float = float(np.deg2rad(50.0))
    max_body_rate_rad_s: float = 10.0
    control_margin: float = 0.1
    gravity_mps2: float = 9.81

    def __post_init__(self) -> None:
        for name in ('mass_kg', 'arm_length_m', 'max_rotor_thrust_n',
                     'yaw_moment_per_thrust_m', 'max_body_rate_rad_s', 'gravity_mps2'):
            value = getattr(self, name)
            require(bool(np.isfinite(value) and value > 0), name, value, 'a finite number > 0')
        object.__setattr__(self, 'inertia_kgm2', tuple(float(v) for v in self.inertia_kgm2))
        require(len(self.inertia_kgm2) == 3
                and all(np.isfinite(v) and v > 0 for v in self.inertia_kgm2),
                'inertia_kgm2', self.inertia_kgm2, 'three finite numbers > 0 (Ixx, Iyy, Izz)')
        require(bool(np.isfinite(self.drag_coefficient_n_s_per_m)
                     and self.drag_coefficient_n_s_per_m >= 0),
                'drag_coefficient_n_s_per_m', self.drag_coefficient_n_s_per_m,
                'a finite number >= 0')
        require(bool(0 < self.max_tilt_rad < np.pi / 2), 'max_tilt_rad', self.max_tilt_rad,
                'in (0, pi/2)')
        require(bool(0 <= self.control_margin < 1), 'control_margin', self.control_margin,
                'in [0, 1)')
        require(self.thrust_to_weight > 1, 'max_rotor_thrust_n', self.max_rotor_thrust_n,
                f'large enough to lift the vehicle (4 rotors > {self.weight_n:.3g} N)')

    @property
    def weight_n(self) -> float:
        return self.mass_kg * self.gravity_mps2

    @property
    def max_collective_thrust_n(self) -> float:
        """Sum of all rotor thrusts at saturation."""
        return 4.0 * self.max_rotor_thrust_n

    @property
    def thrust_to_weight(self) -> float:
        return self.max_collective_thrust_n / self.weight_n

    @property
    def max_roll_moment_nm(self) -> float:
        """Largest roll (or pitch) moment: one rotor at full thrust, its opposite at zero."""
        return self.arm_length_m * self.max_rotor_thrust_n

    @property
    def max_yaw_moment_nm(self) -> float:
        """Largest yaw moment: one spin direction at full thrust, the other at zero."""
        return 2.0 * self.yaw_moment_per_thrust_m * self.max_rotor_thrust_n

    @property
    def inertia(self) -> FloatArray:
        """Body-frame inertia diagonal, [3] kg m^2."""
        return np.asarray(self.inertia_kgm2, dtype=float)

    def replace(self, **changes: float) -> QuadrotorParams:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]


def mixing_matrix(params: QuadrotorParams) -> FloatArray:
    """[4, 4] matrix from rotor thrusts (f1..f4, N) to (collective thrust N, moments body N m)."""
    arm = params.arm_length_m
    gamma = params.yaw_moment_per_thrust_m
    return np.array([
        [1.0, 1.0, 1.0, 1.0],
        [0.0, arm, 0.0, -arm],       # roll: rotor 2 at +y lifts the left side
        [-arm, 0.0, arm, 0.0],       # pitch about +y: rotor 3 at -x lifts the tail
        [gamma, -gamma, gamma, -gamma],
    ])


class Mixer:
    """Motor mixing: rotor thrusts from collective thrust and body moments, saturated."""

    def __init__(self, params: QuadrotorParams) -> None:
        self.params = params
        self.matrix = mixing_matrix(params)  # [4, 4] rotor thrusts -> wrench
        self.inverse = np.linalg.inv(self.matrix)  # [4, 4] wrench -> rotor thrusts

    def rotor_thrusts(self, wrench: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Per-rotor thrusts for commanded ``wrench`` [N, 4] (thrust N, moments body N m).

        Returns:
            ``(clipped [N, 4] N, unclipped [N, 4] N)``: each rotor's thrust is clipped to
            ``[0, max_rotor_thrust_n]``; the unclipped command shows how far it was exceeded.
        """
        unclipped = wrench @ self.inverse.T
        return np.clip(unclipped, 0.0, self.params.max_rotor_thrust_n), unclipped

    def wrench(self, rotor_thrusts: FloatArray) -> FloatArray:
        """(collective thrust, body moments) [N, 4] produced by ``rotor_thrusts`` [N, 4] N."""
        return rotor_thrusts @ self.matrix.T


def cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """Row-wise cross product of [N, 3] arrays (``np.cross`` costs 10x more on small batches)."""
    out = np.empty(a.shape if a.shape == b.shape else np.broadcast_shapes(a.shape, b.shape))
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def rotation_matrices(quaternions_xyzw: FloatArray) -> FloatArray:
    """World-from-body rotation matrices [N, 3, 3] from unit quaternions [N, 4] (x, y, z, w).

    Written out instead of ``scipy.spatial.transform.Rotation`` because this runs four times
    per integration step on small batches, where building Rotation objects dominates.
    """
    x, y, z, w = (quaternions_xyzw[:, i] for i in range(4))
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    out = np.empty((quaternions_xyzw.shape[0], 3, 3))
    out[:, 0, 0] = 1 - 2 * (yy + zz)
    out[:, 0, 1] = 2 * (xy - wz)
    out[:, 0, 2] = 2 * (xz + wy)
    out[:, 1, 0] = 2 * (xy + wz)
    out[:, 1, 1] = 1 - 2 * (xx + zz)
    out[:, 1, 2] = 2 * (yz - wx)
    out[:, 2, 0] = 2 * (xz - wy)
    out[:, 2, 1] = 2 * (yz + wx)
    out[:, 2, 2] = 1 - 2 * (xx + yy)
    return out


def body_z_axes(quaternions_xyzw: FloatArray) -> FloatArray:
    """[N, 3] world-frame body z axes (the thrust directions) of unit quaternions [N, 4]."""
    x, y, z, w = (quaternions_xyzw[:, i] for i in range(4))
    out = np.empty((quaternions_xyzw.shape[0], 3))
    out[:, 0] = 2 * (x * z + w * y)
    out[:, 1] = 2 * (y * z - w * x)
    out[:, 2] = 1 - 2 * (x * x + y * y)
    return out


def state_derivative(state: FloatArray, wrench: FloatArray,
                     params: QuadrotorParams) -> FloatArray:
    """Time derivative of ``state`` [N, 13] under the rotors' ``wrench`` [N, 4] (Newton-Euler).

    ``wrench`` is (collective thrust N, body moments N m), see :meth:`Mixer.wrench`.

    m dv/dt = -m g e3 + R e3 f - c v;  J dω/dt = M - ω × J ω;  dq/dt = q ⊗ (ω, 0) / 2.
    """
    thrust_axis = body_z_axes(state[:, QUATERNION])  # [N, 3] world
    velocity = state[:, VELOCITY]
    omega = state[:, ANGULAR_VELOCITY]  # [N, 3] rad/s, body frame
    derivative = np.empty_like(state)
    derivative[:, POSITION] = velocity
    acceleration = thrust_axis * (wrench[:, :1] / params.mass_kg)
    acceleration -= velocity * (params.drag_coefficient_n_s_per_m / params.mass_kg)
    acceleration[:, 2] -= params.gravity_mps2
    derivative[:, VELOCITY] = acceleration
    q_vec = state[:, 6:9]
    q_w = state[:, 9:10]
    derivative[:, 6:9] = 0.5 * (q_w * omega + cross(q_vec, omega))
    derivative[:, 9] = -0.5 * (q_vec * omega).sum(axis=1)
    inertia = params.inertia
    derivative[:, ANGULAR_VELOCITY] = (wrench[:, 1:] - cross(omega, omega * inertia)) / inertia
    return derivative


def rk4_step(state: FloatArray, wrench: FloatArray, params: QuadrotorParams,
             step_s: float) -> FloatArray:
    """One classical Runge-Kutta step with the rotors' wrench held (zero-order hold).

    The quaternion is renormalised afterwards; RK4 keeps its norm only to O(h^5) per step.
    """
    k1 = state_derivative(state, wrench, params)
    k2 = state_derivative(state + 0.5 * step_s * k1, wrench, params)
    k3 = state_derivative(state + 0.5 * step_s * k2, wrench, params)
    k4 = state_derivative(state + step_s * k3, wrench, params)
    new = state + (step_s / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    new[:, QUATERNION] /= np.linalg.norm(new[:, QUATERNION], axis=1, keepdims=True)
    return new
