"""Flat outputs of a quadrotor and the differential-flatness map to thrust, attitude and rates.

Mellinger and Kumar 2011 (section III): with flat outputs position r(t) and yaw ψ(t), the body
z axis is the direction of m (r'' + g e3), the collective thrust its norm, the body x/y axes
follow from ψ, and the roll/pitch rates from the jerk r''':
``h = m / f (r''' - (z_b · r''') z_b)``, ``p = -h · y_b``, ``q = h · x_b``,
``r = ψ' (e3 · z_b)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uav_synth.errors import UavSynthError
from uav_synth.flight.quadrotor import cross

FloatArray = NDArray[np.float64]



class FlatOutputsError(UavSynthError, ValueError):
    """A reference with the wrong shape, non-finite values or times that do not increase."""


# Below this collective force (N) the thrust direction, and so the attitude, is undefined.
_MIN_FORCE_N = 1e-9


@dataclass(frozen=True)
class FlatOutputs:
    """A reference for the controller, sampled on a time grid (world frame, SI units).

    Attributes:
        t_s: [K] sample times, strictly increasing.
        position_world: [K, 3] m.
        velocity_world: [K, 3] m/s.
        acceleration_world: [K, 3] m/s^2.
        jerk_world: [K, 3] m/s^3.
        yaw_rad: [K] heading of body x about world z.
        yaw_rate_rad_s: [K].
    """

    t_s: FloatArray
    position_world: FloatArray
    velocity_world: FloatArray
    acceleration_world: FloatArray
    jerk_world: FloatArray
    yaw_rad: FloatArray
    yaw_rate_rad_s: FloatArray

    def __post_init__(self) -> None:
        count = np.shape(self.t_s)[0] if np.ndim(self.t_s) == 1 else -1
        if count < 1:
            msg = f'FlatOutputs.t_s must be a non-empty 1-D array, got shape {np.shape(self.t_s)}'
            raise FlatOutputsError(msg)
        expected: dict[str, tuple[int, ...]] = {
            'position_world': (count, 3), 'velocity_world': (count, 3),
            'acceleration_world': (count, 3), 'jerk_world': (count, 3),
            'yaw_rad': (count,), 'yaw_rate_rad_s': (count,)}
        for name, shape in {'t_s': (count,), **expected}.items():
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != shape:
                msg = f'FlatOutputs.{name} has shape {value.shape}, expected {shape}'
                raise FlatOutputsError(msg)
            if not np.all(np.isfinite(value)):
                bad = int(np.argwhere(~np.isfinite(value))[0][0])
                msg = f'FlatOutputs.{name} is not finite at sample {bad} (t={self.t_s[bad]})'
                raise FlatOutputsError(msg)
            object.__setattr__(self, name, value)
        if count > 1 and np.any(np.diff(self.t_s) <= 0):
            msg = 'FlatOutputs.t_s must be strictly increasing'
            raise FlatOutputsError(msg)

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


def flat_outputs_from_trajectory(trajectory: Any, t_s: FloatArray) -> FlatOutputs:
    """Sample a ``FlatTrajectory`` (``.position`` D=3, ``.yaw`` D=1, ``.duration_s``).

    Times past the end hold the final position and yaw at rest, so a simulation may run a
    few steps beyond the plan (needed to interpolate the flight at the last camera frame).
    """
    t_s = np.asarray(t_s, dtype=float)
    duration = float(trajectory.duration_s)
    inside = np.clip(t_s, 0.0, duration)
    after = t_s > duration
    position = np.asarray(trajectory.position.evaluate(inside, 0), dtype=float)
    velocity, acceleration, jerk = (
        np.asarray(trajectory.position.evaluate(inside, order), dtype=float)
        for order in (1, 2, 3))
    yaw = np.asarray(trajectory.yaw.evaluate(inside, 0), dtype=float).reshape(-1)
    yaw_rate = np.asarray(trajectory.yaw.evaluate(inside, 1), dtype=float).reshape(-1)
    for values in (velocity, acceleration, jerk):
        values[after] = 0.0
    yaw_rate[after] = 0.0
    return FlatOutputs(t_s, position, velocity, acceleration, jerk, yaw, yaw_rate)


def desired_axes(force_world: FloatArray, yaw_rad: FloatArray) -> FloatArray:
    """Rotation matrices [N, 3, 3] (world from desired body) with body z along ``force_world``.

    Args:
        force_world: [N, 3] desired collective force (any positive scale).
        yaw_rad: [N] desired heading; body x is the projection of (cos ψ, sin ψ, 0) onto the
            plane normal to body z.
    """
    norm = np.linalg.norm(force_world, axis=1, keepdims=True)
    z_b = np.where(norm > _MIN_FORCE_N, force_world / np.maximum(norm, _MIN_FORCE_N),
                   np.array([0.0, 0.0, 1.0]))
    x_c = np.stack([np.cos(yaw_rad), np.sin(yaw_rad), np.zeros_like(yaw_rad)], axis=1)
    y_b = cross(z_b, x_c)
    y_norm = np.linalg.norm(y_b, axis=1, keepdims=True)
    # Body z horizontal along the yaw direction (a 90° tilt) leaves y_b undefined; never
    # happens within the tilt limits, but must not produce NaN.
    y_b = np.where(y_norm > 1e-9, y_b / np.maximum(y_norm, 1e-9), np.array([0.0, 1.0, 0.0]))
    x_b = cross(y_b, z_b)
    return np.stack([x_b, y_b, z_b], axis=2)


def body_rates(rotation_desired: FloatArray, thrust_n: FloatArray, jerk_world: FloatArray,
               yaw_rate_rad_s: FloatArray, mass_kg: float) -> FloatArray:
    """Feed-forward angular velocity [N, 3] rad/s in the desired body frame, from the jerk."""
    x_b, y_b, z_b = (rotation_desired[:, :, i] for i in range(3))
    along = np.einsum('ij,ij->i', z_b, jerk_world)[:, None]
    h = (mass_kg / np.maximum(thrust_n, _MIN_FORCE_N))[:, None] * (jerk_world - along * z_b)
    p = -np.einsum('ij,ij->i', h, y_b)
    q = np.einsum('ij,ij->i', h, x_b)
    r = yaw_rate_rad_s * z_b[:, 2]
    return np.stack([p, q, r], axis=1)


@dataclass(frozen=True)
class FlatInputs:
    """What a vehicle needs to execute flat outputs: thrust, attitude and body rates.

    Attributes:
        thrust_n: [K] collective thrust.
        rotation_world_from_body: [K, 3, 3].
        tilt_rad: [K] angle between body z and world z.
        angular_velocity_body: [K, 3] rad/s.
    """

    thrust_n: FloatArray
    rotation_world_from_body: FloatArray
    tilt_rad: FloatArray
    angular_velocity_body: FloatArray


def flat_inputs(flat: FlatOutputs, *, mass_kg: float, gravity_mps2: float,
                drag_coefficient_n_s_per_m: float = 0.0) -> FlatInputs:
    """Thrust, attitude and body rates needed to fly ``flat`` (including a known linear drag)."""
    force = mass_kg * flat.acceleration_world + drag_coefficient_n_s_per_m * flat.velocity_world
    force[:, 2] += mass_kg * gravity_mps2
    thrust = np.linalg.norm(force, axis=1)
    rotation = desired_axes(force, flat.yaw_rad)
    # Differentiating the drag term adds c a to the jerk-like term of the rates.
    jerk_like = flat.jerk_world + (drag_coefficient_n_s_per_m / mass_kg) * flat.acceleration_world
    rates = body_rates(rotation, thrust, jerk_like, flat.yaw_rate_rad_s, mass_kg)
    tilt = np.arccos(np.clip(rotation[:, 2, 2], -1.0, 1.0))
    return FlatInputs(thrust, rotation, tilt, rates)
