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
from dataclasses import dataclass

import numpy as np

from uav_common.sensors import Intrinsics
from uav_synth.camera import (
    in_frustum,
    rotation_from_heading_inclination,
    sample_in_frustum,
)
from uav_synth.camera_motion import CameraMotion, first_order_lag, operator_pan_tilt
from uav_synth.scene_config import CameraConfig, TrajectoryConfig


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
            heading, tilt = operator_pan_tilt(want_heading, want_tilt, self.heading_rad,
                                               self.inclination_rad, dt, m)
            return rotation_from_heading_inclination(heading, tilt)
        alpha = 1.0 - np.exp(-dt / m.lag_s)
        # First-order lag y[k] = y[k-1] + alpha (x[k] - y[k-1]), starting from the base pose.
        heading = first_order_lag(want_heading, alpha, self.heading_rad)
        tilt = first_order_lag(want_tilt, alpha, self.inclination_rad)
        return rotation_from_heading_inclination(heading, tilt)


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


_ZERO_VELOCITY = np.zeros(3)
_ZERO_VELOCITY.setflags(write=False)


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


