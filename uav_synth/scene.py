"""Scene sampling: a camera, its frustum, waypoints in it, speed, frame rate, camera motion.

The defaults are the shipped recipe (config/defaults/synth.yaml): continuous far flights
(20-150 m, 2-15 m/s) at 20-60 fps seen by a camera drawn per track from static / sinusoid /
tracking / ptz. The paper's own scenes (Becker et al. 2021, config/paper/synth.yaml): camera
height U(1, 2) m, inclination U(10, 20) deg, frustum between 10 m and 30 m, 3-7 waypoints
uniform in the frustum volume, speed U(1, 8) m/s, frame rate U(10, 20) fps, rest-to-rest
flights, a static camera. The options beyond the paper:

- boundary velocities other than rest (``start_velocity`` / ``end_velocity``: ``free`` leaves
  them to the optimiser, ``sampled`` draws a speed and a direction near the first/last segment);
- ``continuous`` flights: 10-30 waypoints on a smooth random walk through the frustum; the
  generator cuts the first and last segment, so the kept track has no rest or braking prior,
  and per-segment speeds vary (``segment_speed_jitter``) without stopping at waypoints;
- a moving camera (``camera.motion.mode``): ``sinusoid`` pans/tilts as random sinusoids,
  ``tracking`` follows the target with a first-order lag, ``ptz`` re-centres it in discrete
  moves as a pan/tilt operator does (hold while the target is near the centre, slew towards it
  when it leaves a dead zone, stop once it is re-centred);
- any frame-rate range, and a sensor preset (``camera.sensor``) or explicit intrinsics.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from uav_common.configuration import require
from uav_common.sensors import Intrinsics
from uav_synth.camera import (
    INTRINSICS_PRESETS,
    in_frustum,
    rotation_from_heading_inclination,
    sample_in_frustum,
)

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


@dataclass(frozen=True)
class CameraMotion:
    """The sampled parameters of one track's camera motion (see CameraMotionConfig)."""

    mode: str = 'static'
    pan_amplitude_rad: float = 0.0
    tilt_amplitude_rad: float = 0.0
    pan_period_s: float = 1.0
    tilt_period_s: float = 1.0
    pan_phase_rad: float = 0.0
    tilt_phase_rad: float = 0.0
    lag_s: float = 1.0
    deadzone_rad: float = 0.0
    recentre_rad: float = 0.0
    rate_rad_s: float = 0.0
    rate_lag_s: float = 0.1


@dataclass(frozen=True)
class Scene:
    """Everything sampled for one candidate trajectory before planning.

    Attributes:
        intrinsics: Camera intrinsics.
        camera_position_world: ``[3]`` m, optical centre (the camera does not translate).
        heading_rad: Base heading of the optical axis about world z.
        inclination_rad: Base pitch up from horizontal.
        near_m: Frustum near depth.
        far_m: Frustum far depth.
        waypoints_world: ``[M, 3]`` m.
        yaw_rad: ``[M]`` vehicle yaw at the waypoints.
        speed_mps: Nominal speed used for the time allocation.
        segment_speed_factor: ``[M-1]`` per-segment multiplier of ``speed_mps``.
        fps: Frame rate of the camera.
        start_velocity_world: ``[3]`` m/s, or None for a free start velocity.
        end_velocity_world: ``[3]`` m/s, or None for a free end velocity.
        cut_first_last: Keep only the time between the second and the second-to-last waypoint.
        motion: The camera motion parameters.
    """

    intrinsics: Intrinsics
    camera_position_world: np.ndarray
    heading_rad: float
    inclination_rad: float
    near_m: float
    far_m: float
    waypoints_world: np.ndarray
    yaw_rad: np.ndarray
    speed_mps: float
    segment_speed_factor: np.ndarray
    fps: float
    start_velocity_world: np.ndarray | None
    end_velocity_world: np.ndarray | None
    cut_first_last: bool
    motion: CameraMotion

    @property
    def base_rotation_world_from_camera(self) -> np.ndarray:
        """``[3, 3]`` rotation of the camera's initial pose."""
        return rotation_from_heading_inclination(self.heading_rad, self.inclination_rad)

    def camera_rotations(self, t_s: np.ndarray, points_world: np.ndarray) -> np.ndarray:
        """Per-frame world-from-camera rotations ``[T, 3, 3]``.

        Args:
            t_s: ``[T]`` seconds since the first kept frame.
            points_world: ``[T, 3]`` m, target positions (used by the tracking camera).
        """
        m = self.motion
        if m.mode == 'static':
            base = self.base_rotation_world_from_camera
            return np.broadcast_to(base, (len(t_s), 3, 3)).copy()
        if m.mode == 'sinusoid':
            pan = m.pan_amplitude_rad * np.sin(2 * np.pi * t_s / m.pan_period_s + m.pan_phase_rad)
            tilt = m.tilt_amplitude_rad * np.sin(2 * np.pi * t_s / m.tilt_period_s
                                                 + m.tilt_phase_rad)
            # Offsets relative to the phase at t = 0, so the first frame has the base pose and
            # the waypoint sampling (done in the base frustum) stays meaningful.
            pan -= m.pan_amplitude_rad * np.sin(m.pan_phase_rad)
            tilt -= m.tilt_amplitude_rad * np.sin(m.tilt_phase_rad)
            return rotation_from_heading_inclination(self.heading_rad + pan,
                                                     self.inclination_rad + tilt)
        rel = points_world - self.camera_position_world  # [T, 3] world
        want_heading = np.unwrap(np.arctan2(rel[:, 1], rel[:, 0]))
        # Keep the desired heading on the branch nearest the base heading.
        want_heading += 2 * np.pi * np.round((self.heading_rad - want_heading[0]) / (2 * np.pi))
        want_tilt = np.arctan2(rel[:, 2], np.hypot(rel[:, 0], rel[:, 1]))
        dt = 1.0 / self.fps
        if m.mode == 'ptz':
            heading, tilt = _operator_pan_tilt(want_heading, want_tilt, self.heading_rad,
                                               self.inclination_rad, dt, m)
            return rotation_from_heading_inclination(heading, tilt)
        alpha = 1.0 - np.exp(-dt / m.lag_s)
        # First-order lag y[k] = y[k-1] + alpha (x[k] - y[k-1]), starting from the base pose.
        heading = _first_order_lag(want_heading, alpha, self.heading_rad)
        tilt = _first_order_lag(want_tilt, alpha, self.inclination_rad)
        return rotation_from_heading_inclination(heading, tilt)


def import_motion_models(config: CameraMotionConfig) -> None:
    """Import what the configured camera motion needs (scipy.signal for ``tracking``) now.

    scipy.signal costs about a second, so it is not imported with this module; a run imports
    it before it starts rather than in its first candidates (an interrupt that lands during a
    first import of scipy could end the process with SIGINT instead of a clean exit).
    """
    if config.mode == 'tracking' or (config.mode == 'mixed' and config.mixture[2] > 0):
        import scipy.signal  # noqa: F401


def _first_order_lag(target: np.ndarray, alpha: float, initial: float) -> np.ndarray:
    """Discrete first-order low-pass of ``target [T]`` whose state before frame 0 is ``initial``;
    frame 0 keeps ``initial`` (the camera has not reacted yet)."""
    if len(target) == 0:
        return target.copy()
    out = np.empty_like(target)
    out[0] = initial
    if len(target) > 1:
        zi = np.array([(1.0 - alpha) * initial])
        # Imported here: scipy.signal costs about a second of start-up, and only the tracking
        # camera needs it.
        from scipy.signal import lfilter

        out[1:], _ = lfilter([alpha], [1.0, -(1.0 - alpha)], target[:-1], zi=zi)
    return out


def _operator_pan_tilt(want_heading: np.ndarray, want_tilt: np.ndarray, heading0: float,
                       tilt0: float, dt: float, m: CameraMotion) -> tuple[np.ndarray, np.ndarray]:
    """Heading and tilt ``[T]`` of a camera an operator re-centres on the target (``ptz``).

    A two-state machine per frame: *holding* until the angular offset between the optical axis
    and the target (``want_*``) exceeds the dead zone, then *slewing* towards the target at
    ``rate_rad_s`` until the offset is below ``recentre_rad``; the command is capped so that it
    would not pass the target within one frame. The actual angular rate follows the command
    through a first-order lag of ``rate_lag_s``, so moves start and stop smoothly (and may end
    slightly past the re-centre offset). Frame 0 keeps the base pose. A plain loop over frames:
    the state machine is sequential, and tracks are at most a few thousand frames.
    """
    count = len(want_heading)
    heading = np.empty(count)
    tilt = np.empty(count)
    beta = 1.0 - math.exp(-dt / m.rate_lag_s)
    h, v, rate_h, rate_v, slewing = heading0, tilt0, 0.0, 0.0, False
    for k in range(count):
        heading[k], tilt[k] = h, v
        err_h = float(want_heading[k]) - h
        err_v = float(want_tilt[k]) - v
        offset = math.hypot(err_h * math.cos(v), err_v)
        # Hysteresis: a move starts outside the dead zone and ends once re-centred.
        slewing = offset > (m.recentre_rad if slewing else m.deadzone_rad)
        cmd_h = cmd_v = 0.0
        if slewing and offset > 0:
            # Slew rate along the offset, capped so one frame never passes the target.
            speed = min(m.rate_rad_s, offset / dt) / offset
            cmd_h, cmd_v = speed * err_h, speed * err_v
        rate_h += beta * (cmd_h - rate_h)
        rate_v += beta * (cmd_v - rate_v)
        h += rate_h * dt
        v += rate_v * dt
    return heading, tilt


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def _random_walk_cam(rng: np.random.Generator, intrinsics: Intrinsics, cfg: CameraConfig,
                     traj: TrajectoryConfig, count: int) -> np.ndarray:
    """``[count, 3]`` optical-frame waypoints on a smooth random walk that stays in the frustum.

    Each step turns the direction by a Gaussian perturbation; a step that would leave the
    frustum is steered towards a random point inside it instead, so the walk bounces smoothly.
    """
    targets = sample_in_frustum(rng, intrinsics, count + 1, cfg.near_m, cfg.far_m,
                                margin_px=cfg.waypoint_margin_px)
    steps = rng.uniform(traj.walk_step_m[0], traj.walk_step_m[1], count)
    turns = rng.normal(0.0, np.radians(traj.walk_turn_deg), (count, 3))
    points = np.empty((count, 3))
    points[0] = targets[0]
    direction = _unit(rng.normal(size=3))
    for i in range(1, count):
        direction = _unit(direction + turns[i])
        candidate = points[i - 1] + steps[i] * direction
        if not in_frustum(intrinsics, candidate[None], cfg.near_m, cfg.far_m)[0]:
            direction = _unit(targets[i] - points[i - 1])
            candidate = points[i - 1] + min(steps[i], float(
                np.linalg.norm(targets[i] - points[i - 1]))) * direction
        points[i] = candidate
    return points


_STATIC = CameraMotion()
_ZERO_VELOCITY = np.zeros(3)
_ZERO_VELOCITY.setflags(write=False)


def _lerp(u: float, bounds: tuple[float, float]) -> float:
    return bounds[0] + u * (bounds[1] - bounds[0])


@dataclass(frozen=True, eq=False)
class SceneDraws:
    """Every random draw of one scene, before any of them is turned into geometry.

    The pipeline draws per candidate (each candidate has its own stream) and turns the draws
    of many candidates into geometry at once (:func:`uav_synth.pipeline.sampling.group_geometry`;
    :func:`uav_synth.pipeline.sampling.sample_scene` is its batch of one).

    Attributes:
        uniforms: The six scalar draws in [0, 1): height, inclination, heading, speed, fps,
            initial yaw.
        frustum_draws: ``[M, 3]`` uniforms of the waypoints (see
            :func:`uav_synth.camera.frustum_points_from_draws`), or None for a continuous
            flight.
        walk_points_cam: ``[M, 3]`` m optical-frame random-walk waypoints (continuous only).
        segment_speed_factor: ``[M-1]``.
        yaw_steps_rad: ``[M-1]`` yaw change per waypoint.
        start_draw: ``(speed, noise [3])`` of a ``sampled`` start velocity, else None.
        end_draw: Same for the end velocity.
        motion_uniforms: The eight camera-motion draws, or None for a static camera.
    """

    uniforms: list[float]
    frustum_draws: np.ndarray | None
    walk_points_cam: np.ndarray | None
    segment_speed_factor: np.ndarray
    yaw_steps_rad: np.ndarray
    start_draw: tuple[float, np.ndarray] | None
    end_draw: tuple[float, np.ndarray] | None
    motion_uniforms: list[float] | None

    @property
    def waypoint_count(self) -> int:
        return len(self.segment_speed_factor) + 1


@functools.lru_cache(maxsize=64)
def _ones(n: int) -> np.ndarray:
    """A read-only ``[n]`` array of ones, shared (a candidate's numpy calls cost more than its
    arithmetic)."""
    ones = np.ones(n)
    ones.setflags(write=False)
    return ones


@functools.lru_cache(maxsize=16)
def _radians(degrees: float) -> float:
    return float(np.radians(degrees))


def draw_scene(rng: np.random.Generator, camera: CameraConfig,
               trajectory: TrajectoryConfig) -> SceneDraws:
    """All draws of one scene from ``rng``, in the order :func:`sample_scene` makes them.

    Scalars are drawn in one call and mapped by hand: this runs once per candidate, and numpy
    call overhead dominates at these sizes.
    """
    u = rng.random(6).tolist()
    frustum_draws = walk = None
    if trajectory.continuous:
        low, high = trajectory.continuous_waypoints
        count = int(rng.integers(low, high + 1))
        walk = _random_walk_cam(rng, camera.resolved_intrinsics, camera, trajectory, count)
    else:
        low, high = trajectory.waypoints
        count = int(rng.integers(low, high + 1))
        frustum_draws = rng.random((count, 3))
    if trajectory.segment_speed_jitter > 0:
        factor = np.exp(rng.normal(0.0, trajectory.segment_speed_jitter, count - 1))
    else:
        factor = _ones(count - 1)
    yaw_steps = rng.normal(0.0, _radians(trajectory.yaw_step_deg), count - 1)

    def boundary(mode: str) -> tuple[float, np.ndarray] | None:
        if mode != 'sampled':
            return None
        spd = rng.uniform(*trajectory.boundary_speed_mps)
        return spd, rng.normal(0.0, 0.5, 3)

    start = boundary(trajectory.start_velocity)
    end = boundary(trajectory.end_velocity)
    motion = None if camera.motion.mode == 'static' else rng.random(8).tolist()
    return SceneDraws(u, frustum_draws, walk, factor, yaw_steps, start, end, motion)


def camera_motion_from_draws(config: CameraMotionConfig, m: list[float] | None) -> CameraMotion:
    """The sampled camera motion of a scene (the static one when there are no draws)."""
    if m is None:
        return _STATIC
    mode = config.mode
    if mode == 'mixed':
        # The eighth draw picks the mode, so the other draws mean the same in every mode.
        cumulative = np.cumsum(config.mixture) / sum(config.mixture)
        index = int(np.searchsorted(cumulative, m[7], side='right'))
        mode = MIXED_MODES[min(index, len(MIXED_MODES) - 1)]
        if mode == 'static':
            return _STATIC
    deadzone = float(np.radians(_lerp(m[0], config.ptz_deadzone_deg)))
    return CameraMotion(
        mode=mode,
        pan_amplitude_rad=float(np.radians(_lerp(m[0], config.pan_amplitude_deg))),
        tilt_amplitude_rad=float(np.radians(_lerp(m[1], config.tilt_amplitude_deg))),
        pan_period_s=_lerp(m[2], config.period_s), tilt_period_s=_lerp(m[3], config.period_s),
        pan_phase_rad=-np.pi + 2 * np.pi * m[4], tilt_phase_rad=-np.pi + 2 * np.pi * m[5],
        lag_s=_lerp(m[6], config.tracking_lag_s),
        # ptz reuses the draws the sinusoid and tracking parameters come from (independent
        # uniforms), so adding the mode did not change the random stream of the others.
        deadzone_rad=deadzone, recentre_rad=deadzone * _lerp(m[2], config.ptz_recentre_fraction),
        rate_rad_s=float(np.radians(_lerp(m[1], config.ptz_rate_deg_s))),
        rate_lag_s=_lerp(m[6], config.ptz_rate_lag_s))
