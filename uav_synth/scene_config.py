"""What a scene is drawn from: the camera, its motion and the trajectory, as configuration.

:class:`CameraConfig` (sensor or intrinsics, pose ranges, frustum), its
:class:`CameraMotionConfig` (``static``, ``sinusoid``, ``tracking``, ``ptz`` or ``mixed``) and
:class:`TrajectoryConfig` (waypoints, speed, frame rate, boundary velocities, continuous
flights) are the ``camera`` and ``trajectory`` sections of a synthesis config; each checks its
values when built, naming the key of a bad one. The defaults are the shipped recipe
(config/defaults/synth.yaml); what each option draws: :mod:`uav_synth.scene`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from uav_common.configuration import require
from uav_common.sensors import Intrinsics
from uav_synth.camera import INTRINSICS_PRESETS

Range = tuple[float, float]

BOUNDARY_MODES = ('rest', 'free', 'sampled')
MOTION_MODES = ('static', 'sinusoid', 'tracking', 'ptz', 'mixed')
MIXED_MODES = ('static', 'sinusoid', 'tracking', 'ptz')
# Sanity caps of config values (far above anything the paper or the sim-to-real work uses):
# a mistyped value would otherwise ask for arrays of billions of waypoints or frames.
MAX_WAYPOINTS = 1000
MAX_FPS = 1000.0


def _check_range(name: str, value: tuple, *, positive: bool = False,
                 non_negative: bool = False) -> tuple[float, float]:
    require(isinstance(value, tuple | list) and len(value) == 2, name, value,
            'a [low, high] pair')
    require(all(isinstance(v, int | float | np.integer | np.floating)
                and not isinstance(v, bool | np.bool_) for v in value), name, value,
            'a [low, high] pair of numbers (not true/false)')
    try:
        low, high = float(value[0]), float(value[1])
    except OverflowError:  # an int beyond the float range
        low = high = math.inf
    require(bool(np.isfinite(low) and np.isfinite(high)), name, value, 'finite')
    require(low <= high, name, value, 'a range with low <= high')
    if positive:
        require(low > 0, name, value, 'positive')
    if non_negative:
        require(low >= 0, name, value, 'non-negative')
    return low, high


@dataclass(frozen=True)
class CameraMotionConfig:
    """How the camera orientation changes during a track.

    Attributes:
        mode: ``static`` (paper), ``sinusoid`` (pan and tilt as independent random sinusoids)
            or ``tracking`` (the camera turns towards the target through a first-order lag), or
            ``ptz`` (an operator re-centring the target in discrete moves: the camera holds
            while the target's angular offset from the optical axis is inside a dead zone;
            when it leaves it, the camera slews towards the target at a constant rate, reached
            through a first-order lag, until the offset is below a fraction of the dead zone),
            or ``mixed``: each track draws one of the four with the probabilities ``mixture``
            (real footage mixes fixed cameras, shaky mounts and operators following the target).
        mixture: Weights of ``static``, ``sinusoid``, ``tracking`` and ``ptz`` in ``mixed``
            mode; three weights leave ``ptz`` out (weight 0).
        pan_amplitude_deg: Sinusoid pan amplitude range, degrees.
        tilt_amplitude_deg: Sinusoid tilt amplitude range, degrees.
        period_s: Sinusoid period range, seconds (drawn separately for pan and tilt).
        tracking_lag_s: Time constant range of the tracking camera's lag, seconds.
        ptz_deadzone_deg: Range of the ``ptz`` dead zone (angular offset that starts a move).
        ptz_recentre_fraction: Range of the offset that ends a move, as a fraction of the dead
            zone.
        ptz_rate_deg_s: Range of the ``ptz`` slew rate, degrees per second.
        ptz_rate_lag_s: Range of the time constant with which the slew rate is reached and
            left, seconds.
    """

    mode: str = 'mixed'
    mixture: tuple[float, ...] = (1.0, 1.0, 1.0, 0.5)
    pan_amplitude_deg: Range = (0.0, 5.0)
    tilt_amplitude_deg: Range = (0.0, 3.0)
    period_s: Range = (4.0, 20.0)
    tracking_lag_s: Range = (0.2, 1.0)
    ptz_deadzone_deg: Range = (1.0, 8.0)
    ptz_recentre_fraction: Range = (0.1, 0.5)
    ptz_rate_deg_s: Range = (2.0, 20.0)
    ptz_rate_lag_s: Range = (0.05, 0.3)

    def __post_init__(self) -> None:
        require(self.mode in MOTION_MODES, 'camera.motion.mode', self.mode,
                f'one of {", ".join(MOTION_MODES)}')
        require(isinstance(self.mixture, tuple | list) and len(self.mixture) in (3, 4),
                'camera.motion.mixture', self.mixture,
                'three or four weights (static, sinusoid, tracking[, ptz])')
        mixture = tuple(float(w) for w in self.mixture) + (0.0,) * (4 - len(self.mixture))
        require(all(np.isfinite(w) and w >= 0 for w in mixture) and sum(mixture) > 0,
                'camera.motion.mixture', self.mixture, 'non-negative weights with a positive sum')
        object.__setattr__(self, 'mixture', mixture)
        for name, kw in (('pan_amplitude_deg', {'non_negative': True}),
                         ('tilt_amplitude_deg', {'non_negative': True}),
                         ('period_s', {'positive': True}), ('tracking_lag_s', {'positive': True}),
                         ('ptz_deadzone_deg', {'positive': True}),
                         ('ptz_recentre_fraction', {'non_negative': True}),
                         ('ptz_rate_deg_s', {'positive': True}),
                         ('ptz_rate_lag_s', {'positive': True})):
            object.__setattr__(self, name, _check_range(f'camera.motion.{name}',
                                                        getattr(self, name), **kw))


@dataclass(frozen=True)
class CameraConfig:
    """Camera intrinsics, pose distribution and frustum.

    Attributes:
        sensor: Intrinsics preset: ``paper``, ``anti_uav_ir`` or ``anti_uav_eo``.
        intrinsics: Explicit intrinsics; overrides ``sensor`` when given.
        height_m: Range of the camera height above ground, metres.
        inclination_deg: Range of the pitch up from horizontal, degrees.
        heading_deg: Range of the heading about world z, degrees (no effect on image tracks of
            a static camera; it only rotates the world coordinates).
        near_m: Near plane depth of the frustum, metres.
        far_m: Far plane depth of the frustum, metres.
        waypoint_margin_px: Waypoints are sampled at least this far inside the image border.
        motion: Camera motion during a track.
    """

    sensor: str = 'paper'
    intrinsics: Intrinsics | None = None
    height_m: Range = (1.0, 2.0)
    inclination_deg: Range = (10.0, 20.0)
    heading_deg: Range = (0.0, 360.0)
    near_m: float = 20.0
    far_m: float = 150.0
    waypoint_margin_px: float = 0.0
    motion: CameraMotionConfig = field(default_factory=CameraMotionConfig)

    def __post_init__(self) -> None:
        require(self.intrinsics is not None or self.sensor in INTRINSICS_PRESETS,
                'camera.sensor', self.sensor, f'one of {", ".join(INTRINSICS_PRESETS)}')
        object.__setattr__(self, 'height_m', _check_range('camera.height_m', self.height_m))
        object.__setattr__(self, 'inclination_deg',
                           _check_range('camera.inclination_deg', self.inclination_deg))
        object.__setattr__(self, 'heading_deg', _check_range('camera.heading_deg',
                                                             self.heading_deg))
        require(np.isfinite(self.near_m) and self.near_m > 0, 'camera.near_m', self.near_m,
                'positive')
        require(np.isfinite(self.far_m) and self.far_m > self.near_m, 'camera.far_m',
                self.far_m, f'greater than near_m={self.near_m}')
        lo, hi = self.inclination_deg
        require(lo > -90 and hi < 90, 'camera.inclination_deg', self.inclination_deg,
                'within (-90, 90) degrees')
        intr = self.resolved_intrinsics
        require(0 <= 2 * self.waypoint_margin_px < min(intr.width_px, intr.height_px),
                'camera.waypoint_margin_px', self.waypoint_margin_px,
                'non-negative and below half the image size')

    @property
    def resolved_intrinsics(self) -> Intrinsics:
        return self.intrinsics if self.intrinsics is not None else INTRINSICS_PRESETS[self.sensor]


@dataclass(frozen=True)
class TrajectoryConfig:
    """Waypoints, timing and boundary conditions of one flight.

    Attributes:
        waypoints: Inclusive range of the number of waypoints (rest-to-rest mode; at most
            ``MAX_WAYPOINTS``, as ``continuous_waypoints``).
        speed_mps: Range of the constant speed used to allocate segment times, m/s.
        fps: Range of the camera frame rate, frames per second (at most ``MAX_FPS``).
        start_velocity: ``rest`` (paper), ``free`` (optimised) or ``sampled``.
        end_velocity: Same choices for the last waypoint.
        boundary_speed_mps: Speed range of a ``sampled`` boundary velocity, m/s.
        continuous: Long random-walk flights cut mid-flight instead of rest-to-rest.
        continuous_waypoints: Inclusive range of the waypoint count of a continuous flight.
        walk_step_m: Range of the distance between consecutive random-walk waypoints, m.
        walk_turn_deg: Standard deviation of the direction change per random-walk step, deg.
        segment_speed_jitter: Log-normal sigma of a per-segment speed factor (0 = constant).
        yaw_step_deg: Standard deviation of the yaw change between waypoints, degrees.
    """

    waypoints: tuple[int, int] = (3, 7)
    speed_mps: Range = (2.0, 15.0)
    fps: Range = (20.0, 60.0)
    start_velocity: str = 'rest'
    end_velocity: str = 'rest'
    boundary_speed_mps: Range = (1.0, 8.0)
    continuous: bool = True
    continuous_waypoints: tuple[int, int] = (10, 30)
    walk_step_m: Range = (10.0, 40.0)
    walk_turn_deg: float = 10.0
    segment_speed_jitter: float = 0.1
    yaw_step_deg: float = 45.0

    def __post_init__(self) -> None:
        for name in ('waypoints', 'continuous_waypoints'):
            value = getattr(self, name)
            low, high = _check_range(f'trajectory.{name}', value)
            require(low == int(low) and high == int(high), f'trajectory.{name}', value,
                    'integers')
            require(low >= 2, f'trajectory.{name}', value, 'at least two waypoints')
            require(high <= MAX_WAYPOINTS, f'trajectory.{name}', value,
                    f'at most {MAX_WAYPOINTS} waypoints')
            object.__setattr__(self, name, (int(low), int(high)))
        if self.continuous:
            require(self.continuous_waypoints[0] >= 4, 'trajectory.continuous_waypoints',
                    self.continuous_waypoints,
                    'at least 4 (the first and last segment are cut)')
        object.__setattr__(self, 'speed_mps', _check_range('trajectory.speed_mps',
                                                           self.speed_mps, positive=True))
        object.__setattr__(self, 'fps', _check_range('trajectory.fps', self.fps, positive=True))
        require(self.fps[1] <= MAX_FPS, 'trajectory.fps', self.fps, f'at most {MAX_FPS:g} fps')
        object.__setattr__(self, 'boundary_speed_mps',
                           _check_range('trajectory.boundary_speed_mps',
                                        self.boundary_speed_mps, non_negative=True))
        object.__setattr__(self, 'walk_step_m', _check_range('trajectory.walk_step_m',
                                                             self.walk_step_m, positive=True))
        for name in ('start_velocity', 'end_velocity'):
            value = getattr(self, name)
            require(value in BOUNDARY_MODES, f'trajectory.{name}', value,
                    f'one of {", ".join(BOUNDARY_MODES)}')
        for name in ('walk_turn_deg', 'segment_speed_jitter', 'yaw_step_deg'):
            value = getattr(self, name)
            require(bool(np.isfinite(value)) and value >= 0, f'trajectory.{name}', value,
                    'a non-negative number')
        require(isinstance(self.continuous, bool), 'trajectory.continuous', self.continuous,
                'true or false')
