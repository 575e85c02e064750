"""Synthetic trajectory generation: sample a scene, plan a minimum-snap flight, project, check.

One candidate (``generate_one``) follows the paper's pipeline: draw the camera and waypoints
(:mod:`uav_synth.scene`), allocate segment times from a sampled speed, plan the flat outputs
(position: minimum snap, yaw: minimum acceleration) through
:func:`uav_synth.mst.planning.plan_flat_trajectory`, sample at the camera frame rate, project
into the image and apply the sanity checks. A candidate that fails a check is a
:class:`Rejection` with a reason from :data:`REJECTION_REASONS`.

Reproducibility: candidate ``i`` of a run with seed ``s`` always draws from
``SeedSequence([s, i])``, and :func:`generate` accepts candidates in index order, so the
accepted set and its order do not depend on the worker count or chunking.

Flight seam: ``SynthConfig.flight`` selects ``plan`` (the planned trajectory is the flight, as
in the paper) or a simulated flight registered in :data:`FLIGHT_MODELS` (``pd`` is provided by
:mod:`uav_synth.flight`). A flight model gets the planned trajectory, the frame times and the
candidate's generator and returns the flown positions and yaw; the record then also carries
``planned_points_world``.
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import logging
import os
import time
from collections import Counter
from collections.abc import Callable, Generator, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Protocol, cast

import numpy as np
from tqdm import tqdm

from uav_common.configuration import require
from uav_synth.camera import (
    frustum_points_from_draws,
    project_points_batched,
    project_world,
    rotation_from_heading_inclination,
)
from uav_synth.dataset import TrajectoryRecord
from uav_synth.errors import InfeasibleError, SolverError, UavSynthError
from uav_synth.mst.polynomial import evaluate_gathered
from uav_synth.scene import (
    CameraConfig,
    Scene,
    SceneDraws,
    TrajectoryConfig,
    camera_motion_from_draws,
    draw_scene,
    sample_scene,
    scene_from_draws,
)
from uav_synth.workers import bind_to_parent, kill_processes

logger = logging.getLogger(__name__)

REJECTION_REASONS = ('solver_failed', 'too_short', 'too_long', 'non_finite', 'behind_camera',
                     'left_image', 'pixel_step', 'infeasible_flight', 'below_ground')
OUTSIDE_POLICIES = ('reject', 'longest_run')
# Candidates per task sent to a worker: large enough to amortise pickling, small enough that
# the last chunk does not waste much work past the requested count.
CHUNK_SIZE = 256


class GenerationError(UavSynthError):
    """A generation run that cannot reach the requested count (nearly everything rejected)."""


class FlightModel(Protocol):
    """Turns a planned trajectory into a flown one (e.g. a PD-controlled quadrotor)."""

    def __call__(self, trajectory: Any, t_s: np.ndarray, rng: np.random.Generator
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Return flown ``points_world [T, 3]`` m and ``yaw_rad [T]`` at flight times ``t_s``."""
        ...


# name -> 'module:function' of a FlightModel, imported lazily so the plan-only path never
# imports the simulator.
FLIGHT_MODELS: dict[str, str] = {'pd': 'uav_synth.flight:fly_pd'}
# name -> 'module:function' flying many plans in one simulation:
# ``(trajectories, t_s_list) -> [(points_world, yaw_rad) | InfeasibleError]``, each result
# what the FlightModel gives for that plan (the generator flies a chunk's plans together).
FLIGHT_BATCH_MODELS: dict[str, str] = {'pd': 'uav_synth.generator:_fly_pd_generator_rate'}
# Simulation rate of generated pd flights. bench_flight.py compares 500 Hz with 200 Hz on
# generated plans: the flown tracks differ by well under a millimetre, far below a pixel at
# the 10-30 m frustum depths, while 200 Hz costs 2.5x less.
PD_FLIGHT_RATE_HZ = 200.0
# One flown plan, ``(points_world [T, 3] m, yaw_rad [T])``, or why it could not be flown.
_Flight = tuple[np.ndarray, np.ndarray] | InfeasibleError
# What a group run asks generate_batch to fly: ``(plans, t_s, rngs)``, one entry per plan.
_FlightRequest = tuple[list[Any], list[np.ndarray], list[np.random.Generator]]


@dataclass(frozen=True)
class ChecksConfig:
    """Sanity checks and abort criteria of one candidate.

    Attributes:
        min_frames: Fewest frames a kept track may have (8 observed + 12 future = 20).
        max_frames: Most frames a kept track may have.
        max_step_px: Largest allowed image displacement between consecutive frames, px.
        outside: ``reject`` a candidate with any frame behind the camera or outside the image,
            or keep its ``longest_run`` of consecutive visible frames.
        min_altitude_m: If set, reject flights whose kept part dips below this world z
            (the lower frustum reaches under the ground for low inclinations; the paper does
            not say, so the default keeps them).
    """

    min_frames: int = 20
    max_frames: int = 2000
    max_step_px: float = 150.0
    outside: str = 'reject'
    min_altitude_m: float | None = None

    def __post_init__(self) -> None:
        require(self.min_altitude_m is None or bool(np.isfinite(self.min_altitude_m)),
                'checks.min_altitude_m', self.min_altitude_m, 'null or a finite number')
        require(int(self.min_frames) == self.min_frames and self.min_frames >= 2,
                'checks.min_frames', self.min_frames, 'an integer >= 2')
        require(int(self.max_frames) == self.max_frames and self.max_frames >= self.min_frames,
                'checks.max_frames', self.max_frames, f'an integer >= min_frames='
                f'{self.min_frames}')
        require(bool(np.isfinite(self.max_step_px)) and self.max_step_px > 0,
                'checks.max_step_px', self.max_step_px, 'positive')
        require(self.outside in OUTSIDE_POLICIES, 'checks.outside', self.outside,
                f'one of {", ".join(OUTSIDE_POLICIES)}')
        object.__setattr__(self, 'min_frames', int(self.min_frames))
        object.__setattr__(self, 'max_frames', int(self.max_frames))


@dataclass(frozen=True)
class SynthConfig:
    """The whole generator configuration (see config/synth_default.yaml).

    Attributes:
        camera: Camera intrinsics, pose distribution, frustum and motion.
        trajectory: Waypoints, timing, frame rate and boundary conditions.
        checks: Sanity checks and abort criteria.
        flight: ``plan`` (project the planned trajectory) or a key of FLIGHT_MODELS.
    """

    camera: CameraConfig = field(default_factory=CameraConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    checks: ChecksConfig = field(default_factory=ChecksConfig)
    flight: str = 'plan'

    def __post_init__(self) -> None:
        modes = ('plan', *FLIGHT_MODELS)
        require(self.flight in modes, 'flight', self.flight, f'one of {", ".join(modes)}')


@dataclass(frozen=True)
class Rejection:
    """A candidate that failed a check; ``index`` and ``seed`` reproduce it."""

    index: int
    seed: int
    reason: str
    detail: str = ''


@dataclass
class GenerationResult:
    """What :func:`generate` produced.

    Attributes:
        records: The accepted trajectories, ordered by candidate index.
        candidates: Candidates examined up to the last accepted one.
        rejections: Count per reason among those candidates.
        solver_failures: ``'index=.. seed=..: message'`` of the first few solver failures.
    """

    records: list[TrajectoryRecord]
    candidates: int
    rejections: dict[str, int]
    solver_failures: list[str] = field(default_factory=list)

    def metadata(self, seed: int) -> dict[str, Any]:
        """Generation statistics for the dataset manifest (no wall-clock values)."""
        return {'seed': int(seed), 'accepted': len(self.records),
                'candidates': int(self.candidates),
                'rejections': {k: int(v) for k, v in sorted(self.rejections.items())},
                'solver_failures': list(self.solver_failures)}


class _Timer:
    """Accumulates seconds per stage when a dict is given; free when it is None."""

    __slots__ = ('last', 'totals')

    def __init__(self, totals: dict[str, float] | None) -> None:
        self.totals = totals
        self.last = time.perf_counter() if totals is not None else 0.0

    def lap(self, stage: str) -> None:
        if self.totals is not None:
            now = time.perf_counter()
            self.totals[stage] = self.totals.get(stage, 0.0) + now - self.last
            self.last = now


@functools.cache
def _fixed_boundaries() -> tuple[Any, Any]:
    """The (rest, free) boundary conditions, built once: they are immutable and per-candidate
    construction was a measurable share of a candidate's time."""
    from uav_synth.mst.planning import BoundaryCondition

    return BoundaryCondition.rest(), BoundaryCondition.free()


def _boundary(velocity_world: np.ndarray | None) -> Any:
    """The optimisation core's boundary condition for a fixed (or free) velocity."""
    from uav_synth.mst.planning import BoundaryCondition

    rest, free = _fixed_boundaries()
    if velocity_world is None:
        return free
    if not velocity_world.any():
        return rest
    return BoundaryCondition.moving(velocity_world)


def _plan(scene: Scene) -> tuple[Any, np.ndarray]:
    """Plan the flat outputs through the scene's waypoints; returns (trajectory, times_s)."""
    from uav_synth.mst.planning import plan_flat_trajectory
    from uav_synth.mst.timing import allocate_segment_times

    times = np.asarray(allocate_segment_times(scene.waypoints_world, scene.speed_mps),
                       dtype=np.float64) / scene.segment_speed_factor
    trajectory = plan_flat_trajectory(scene.waypoints_world, times, yaw_rad=scene.yaw_rad,
                                      start=_boundary(scene.start_velocity_world),
                                      end=_boundary(scene.end_velocity_world))
    return trajectory, times


def _fly_pd_generator_rate(trajectories: Sequence[Any], t_s: Sequence[np.ndarray]
                           ) -> list[Any]:
    """The batched ``pd`` model at :data:`PD_FLIGHT_RATE_HZ`."""
    from uav_synth.flight import SimulationConfig, fly_pd_batch

    return fly_pd_batch(trajectories, t_s, config=SimulationConfig(rate_hz=PD_FLIGHT_RATE_HZ))


def _flight_batch_model(name: str) -> Callable[..., list[Any]] | None:
    if name not in FLIGHT_BATCH_MODELS:
        return None
    module_name, _, function = FLIGHT_BATCH_MODELS[name].partition(':')
    try:
        return getattr(importlib.import_module(module_name), function)
    except (ImportError, AttributeError) as exc:
        msg = f'flight={name!r} needs {FLIGHT_BATCH_MODELS[name]}, which is not available ({exc})'
        raise GenerationError(msg) from exc


def _flight_model(name: str) -> FlightModel:
    module_name, _, function = FLIGHT_MODELS[name].partition(':')
    try:
        module = importlib.import_module(module_name)
        return getattr(module, function)
    except (ImportError, AttributeError) as exc:
        msg = f'flight={name!r} needs {FLIGHT_MODELS[name]}, which is not available ({exc})'
        raise GenerationError(msg) from exc


def _longest_run(mask: np.ndarray) -> tuple[int, int]:
    """``[start, stop)`` of the longest run of True in ``mask`` (``(0, 0)`` if none)."""
    if not mask.any():
        return 0, 0
    padded = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    starts, stops = edges[::2], edges[1::2]
    best = int(np.argmax(stops - starts))
    return int(starts[best]), int(stops[best])


def _rotations(scene: Scene, t_track_s: np.ndarray, points_world: np.ndarray) -> np.ndarray:
    """``[3, 3]`` for a static camera (one rotation projects faster than T copies; they are
    expanded for the record), else ``[T, 3, 3]`` per frame."""
    if scene.motion.mode == 'static':
        return scene.base_rotation_world_from_camera
    return scene.camera_rotations(t_track_s, points_world)


def generate_one(config: SynthConfig, seed: int, index: int, *,
                 timings: dict[str, float] | None = None) -> TrajectoryRecord | Rejection:
    """Generate candidate ``index`` of the run with ``seed``.

    The batched path with a batch of one: the record is the one :func:`generate` accepts
    for this (seed, index), bit for bit.

    Args:
        config: The generator configuration.
        seed: The run's seed.
        index: The candidate index; the candidate draws from ``SeedSequence([seed, index])``.
        timings: If given, seconds spent per stage (sample, solve, projection, checks) are
            added to it (for the benchmark).

    Returns:
        The accepted record, or the Rejection saying why not.
    """
    return generate_batch(config, seed, [index], timings=timings)[0]


def generate_one_reference(config: SynthConfig, seed: int, index: int, *,
                           timings: dict[str, float] | None = None
                           ) -> TrajectoryRecord | Rejection:
    """Candidate ``index`` through the per-candidate pipeline (one solve, one projection).

    The reference the batched path is tested against (equal to floating-point rounding) and
    the baseline of benchmarks/bench_generate.py; :func:`generate` does not use it.
    """
    timer = _Timer(timings)
    rng = np.random.default_rng(np.random.SeedSequence([seed, index]))
    scene = sample_scene(rng, config.camera, config.trajectory)
    timer.lap('sample')
    return _generate_from_scene(config, seed, index, scene, rng, timer)


def _generate_from_scene(config: SynthConfig, seed: int, index: int, scene: Scene,
                         rng: np.random.Generator, timer: _Timer
                         ) -> TrajectoryRecord | Rejection:
    """The per-candidate pipeline after sampling (see generate_one_reference)."""
    try:
        trajectory, segment_times = _plan(scene)
    except (SolverError, InfeasibleError, np.linalg.LinAlgError) as exc:
        timer.lap('solve')
        detail = f'candidate index={index} seed={seed}: {type(exc).__name__}: {exc}'
        logger.debug('solver failure: %s', detail)
        return Rejection(index, seed, 'solver_failed', detail)
    timer.lap('solve')

    checks = config.checks
    breakpoints = np.concatenate([[0.0], np.cumsum(segment_times)])
    if scene.cut_first_last:
        t0, t1 = float(breakpoints[1]), float(breakpoints[-2])
    else:
        t0, t1 = 0.0, float(breakpoints[-1])
    frames = int(np.floor((t1 - t0) * scene.fps + 1e-9)) + 1
    if frames < checks.min_frames:
        timer.lap('checks')
        return Rejection(index, seed, 'too_short', f'{frames} frames')
    if frames > checks.max_frames and checks.outside == 'reject':
        timer.lap('checks')
        return Rejection(index, seed, 'too_long', f'{frames} frames')
    t_flight = t0 + np.arange(frames) / scene.fps  # [T] s since the flight started
    points = trajectory.position.evaluate(t_flight)  # [T, 3] m world
    yaw: np.ndarray | None = None  # planned yaw is evaluated once the checks pass
    planned = None
    if config.flight != 'plan':
        if checks.outside == 'reject':
            # A simulated flight costs seconds, planning milliseconds: reject on the plan's
            # own visibility first (the controller follows the plan closely) and fly only
            # candidates whose plan stays in view; the flown positions are checked again below.
            _, pre_front, pre_visible = project_world(
                scene.intrinsics, points, scene.camera_position_world,
                _rotations(scene, t_flight - t0, points))
            if not pre_visible.all():
                timer.lap('solve')
                reason = 'behind_camera' if not pre_front.all() else 'left_image'
                return Rejection(index, seed, reason, 'the planned trajectory leaves the view')
        planned = points
        try:
            points, yaw = _flight_model(config.flight)(trajectory, t_flight, rng)
        except InfeasibleError as exc:  # beyond the vehicle's thrust/tilt/rate: never flown
            timer.lap('solve')
            return Rejection(index, seed, 'infeasible_flight', str(exc))
    timer.lap('solve')

    rotations = _rotations(scene, t_flight - t0, points)
    uv, in_front, visible = project_world(scene.intrinsics, points,
                                          scene.camera_position_world, rotations)
    timer.lap('projection')

    if not np.isfinite(points).all() or (yaw is not None and not np.isfinite(yaw).all()):
        timer.lap('checks')
        return Rejection(index, seed, 'non_finite', 'trajectory evaluated to NaN or inf')
    if not visible.all():
        if checks.outside == 'reject':
            timer.lap('checks')
            if not in_front.all():
                return Rejection(index, seed, 'behind_camera',
                                 f'{int((~in_front).sum())} of {frames} frames')
            return Rejection(index, seed, 'left_image',
                             f'{int((~visible).sum())} of {frames} frames outside the image')
        start, stop = _longest_run(visible)
        reason = 'behind_camera' if not in_front[visible.argmin()] else 'left_image'
        if stop - start < checks.min_frames:
            timer.lap('checks')
            return Rejection(index, seed, reason, f'longest visible run {stop - start} frames')
        keep = slice(start, stop)
        uv, points, t_flight = uv[keep], points[keep], t_flight[keep]
        yaw = yaw[keep] if yaw is not None else None
        rotations = rotations[keep] if rotations.ndim == 3 else rotations
        planned = planned[keep] if planned is not None else None
        t0 += start / scene.fps
        frames = stop - start
    if frames > checks.max_frames:
        timer.lap('checks')
        return Rejection(index, seed, 'too_long', f'{frames} frames')
    if checks.min_altitude_m is not None and points[:, 2].min() < checks.min_altitude_m:
        timer.lap('checks')
        return Rejection(index, seed, 'below_ground', f'z down to {points[:, 2].min():.2f} m')
    step = np.max(np.linalg.norm(np.diff(uv, axis=0), axis=1)) if frames > 1 else 0.0
    if step > checks.max_step_px:
        timer.lap('checks')
        return Rejection(index, seed, 'pixel_step', f'{step:.1f} px in one frame')
    if yaw is None:
        yaw = trajectory.yaw.evaluate(t_flight)[:, 0]  # [T] rad
    timer.lap('checks')

    record = TrajectoryRecord(
        index=index, seed=seed, fps=scene.fps, stamps_s=np.arange(frames) / scene.fps,
        track_uv=uv, intrinsics=scene.intrinsics,
        camera_position_world=np.broadcast_to(scene.camera_position_world, (frames, 3)).copy(),
        camera_rotation_world_from_camera=(np.ascontiguousarray(rotations) if rotations.ndim == 3
                                           else np.broadcast_to(rotations, (frames, 3, 3)).copy()),
        points_world=points, yaw_rad=yaw, waypoints_world=scene.waypoints_world,
        segment_times_s=segment_times, speed_mps=scene.speed_mps, time_offset_s=t0,
        planned_points_world=planned)
    timer.lap('checks')
    return record


# ---------------------------------------------------------------------------------------------
# Batched path: many candidates per numpy call


@functools.cache
def _boundary_templates(mode: str) -> Any:
    """The optimisation core's boundary condition shared by a group (velocity overridden per
    candidate for ``sampled``)."""
    from uav_synth.mst.planning import BoundaryCondition

    if mode == 'rest':
        return BoundaryCondition.rest()
    if mode == 'free':
        return BoundaryCondition.free()
    return BoundaryCondition.moving((0.0, 0.0, 0.0))


def _lerp(u: np.ndarray, bounds: tuple[float, float]) -> np.ndarray:
    return bounds[0] + u * (bounds[1] - bounds[0])


def _unit_rows(v: np.ndarray) -> np.ndarray:
    """Rows of ``v [B, 3]`` scaled to unit length (zero rows stay zero)."""
    n = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2])
    return v / np.where(n > 0, n, 1.0)[:, None]


@dataclass
class _Group:
    """Candidates of one chunk with the same waypoint count M: arrays over the group (G)."""

    members: list[int]  # [G] positions in the chunk
    height: np.ndarray  # [G] m
    heading: np.ndarray  # [G] rad
    inclination: np.ndarray  # [G] rad
    speed: np.ndarray  # [G] m/s
    fps: np.ndarray  # [G]
    rotation: np.ndarray  # [G, 3, 3] world from camera (base pose)
    position: np.ndarray  # [G, 3] m camera centre
    waypoints: np.ndarray  # [G, M, 3] m world
    yaw: np.ndarray  # [G, M] rad
    times: np.ndarray  # [G, M-1] s
    start_velocity: np.ndarray | None  # [G, 3] m/s ('sampled' only)
    end_velocity: np.ndarray | None


def _group_geometry(config: SynthConfig, draws: list[SceneDraws], members: list[int]
                    ) -> tuple[_Group, list[int]]:
    """The scene geometry of a group, vectorised; also the members that need the
    per-candidate path (a degenerate draw the batched solve cannot pose the same way)."""
    cam, traj = config.camera, config.trajectory
    intr = cam.resolved_intrinsics
    d = [draws[p] for p in members]
    u = np.array([x.uniforms for x in d])  # [G, 6]
    height = _lerp(u[:, 0], cam.height_m)
    inclination = np.radians(_lerp(u[:, 1], cam.inclination_deg))
    heading = np.radians(_lerp(u[:, 2], cam.heading_deg))
    speed = _lerp(u[:, 3], traj.speed_mps)
    fps = _lerp(u[:, 4], traj.fps)
    yaw0 = -np.pi + 2 * np.pi * u[:, 5]
    R = rotation_from_heading_inclination(heading, inclination)  # [G, 3, 3]
    position = np.zeros((len(d), 3))
    position[:, 2] = height
    # The trajectory mode decides which of the two draws every scene has.
    if traj.continuous:
        walks = cast(list[np.ndarray], [x.walk_points_cam for x in d])
        points_cam = np.stack(walks)  # [G, M, 3] optical
    else:
        frustum_draws = cast(list[np.ndarray], [x.frustum_draws for x in d])
        points_cam = frustum_points_from_draws(
            intr, np.stack(frustum_draws), cam.near_m, cam.far_m,
            margin_px=cam.waypoint_margin_px)
    waypoints = np.empty_like(points_cam)  # [G, M, 3] world: R p + c, written out (see camera)
    for i in range(3):
        waypoints[:, :, i] = (points_cam[:, :, 0] * R[:, i, 0, None]
                              + points_cam[:, :, 1] * R[:, i, 1, None]
                              + points_cam[:, :, 2] * R[:, i, 2, None] + position[:, i, None])
    steps = np.stack([x.yaw_steps_rad for x in d])  # [G, M-1]
    yaw = np.empty(waypoints.shape[:2])
    yaw[:, 0] = yaw0
    yaw[:, 1:] = yaw0[:, None] + np.cumsum(steps, axis=1)
    delta = np.diff(waypoints, axis=1)  # [G, M-1, 3]
    distance = np.sqrt(delta[..., 0] * delta[..., 0] + delta[..., 1] * delta[..., 1]
                       + delta[..., 2] * delta[..., 2])
    factor = np.stack([x.segment_speed_factor for x in d])
    times = distance / speed[:, None] / factor
    fallback = ~(distance > 0).all(axis=1)

    def sampled(mode: str, which: str, segment: np.ndarray) -> np.ndarray | None:
        if mode != 'sampled':
            return None
        spd = np.array([getattr(x, which)[0] for x in d])
        noise = np.stack([getattr(x, which)[1] for x in d])
        velocity = spd[:, None] * _unit_rows(_unit_rows(segment) + noise)
        # A zero velocity is a rest condition (acceleration and jerk fixed too) in _boundary.
        fallback[~velocity.any(axis=1)] = True
        return velocity

    start = sampled(traj.start_velocity, 'start_draw', delta[:, 0])
    end = sampled(traj.end_velocity, 'end_draw', delta[:, -1])
    group = _Group(list(members), height, heading, inclination, speed, fps, R, position,
                   waypoints, yaw, times, start, end)
    return group, np.flatnonzero(fallback).tolist()


def _select(group: _Group, keep: np.ndarray) -> _Group:
    """The group restricted to the members where ``keep [G]`` is True."""
    values = {name: (value[keep] if isinstance(value, np.ndarray) else value)
              for name, value in vars(group).items()}
    values['members'] = [m for m, k in zip(group.members, keep.tolist(), strict=True) if k]
    return _Group(**values)


def _plan_group(config: SynthConfig, group: _Group) -> Any:
    """The batched plan of a group (a FlatTrajectoryBatch)."""
    from uav_synth.mst.planning import plan_flat_trajectories

    traj = config.trajectory
    return plan_flat_trajectories(
        group.waypoints, group.times, yaw_rad=group.yaw,
        start=_boundary_templates(traj.start_velocity), end=_boundary_templates(traj.end_velocity),
        start_velocity_mps=group.start_velocity, end_velocity_mps=group.end_velocity)


def _scene_of(config: SynthConfig, group: _Group, g: int, draws: SceneDraws) -> Scene:
    """Member ``g`` of a group as a Scene (for the per-candidate camera motion)."""
    traj = config.trajectory
    return Scene(intrinsics=config.camera.resolved_intrinsics,
                 camera_position_world=group.position[g], heading_rad=float(group.heading[g]),
                 inclination_rad=float(group.inclination[g]), near_m=config.camera.near_m,
                 far_m=config.camera.far_m, waypoints_world=group.waypoints[g],
                 yaw_rad=group.yaw[g], speed_mps=float(group.speed[g]),
                 segment_speed_factor=draws.segment_speed_factor, fps=float(group.fps[g]),
                 start_velocity_world=None, end_velocity_world=None,
                 cut_first_last=traj.continuous,
                 motion=camera_motion_from_draws(config.camera.motion, draws.motion_uniforms))


def generate_batch(config: SynthConfig, seed: int, indices: Sequence[int], *,
                   timings: dict[str, float] | None = None
                   ) -> list[TrajectoryRecord | Rejection]:
    """Candidates ``indices`` of the run with ``seed``, in that order, batched.

    Each candidate draws its scene from its own stream (``SeedSequence([seed, i])``); the
    candidates are then grouped by waypoint count and every group is solved, sampled,
    projected and checked in stacked numpy calls. Every operation is per candidate (stacked
    LAPACK calls, element-wise arithmetic, written-out small products), so a candidate's
    result does not depend on which other candidates share its batch: any chunking and any
    worker count give the same bytes.

    Args:
        config: The generator configuration.
        seed: The run's seed.
        indices: Candidate indices.
        timings: If given, seconds per stage are added to it (for the benchmark).
    """
    timer = _Timer(timings)
    cam, traj = config.camera, config.trajectory
    rngs = [np.random.default_rng(np.random.SeedSequence([seed, i])) for i in indices]
    draws = [draw_scene(rng, cam, traj) for rng in rngs]
    results: list[TrajectoryRecord | Rejection | None] = [None] * len(draws)
    by_count: dict[int, list[int]] = {}
    for position, d in enumerate(draws):
        by_count.setdefault(d.waypoint_count, []).append(position)
    timer.lap('sample')

    def reference(p: int) -> None:
        # The per-candidate pipeline on the same draws (rare: degenerate problems).
        scene = scene_from_draws(draws[p], cam, traj)
        results[p] = _generate_from_scene(config, seed, indices[p], scene, rngs[p], timer)

    runs: list[Generator[_FlightRequest, list[_Flight], None]] = []
    for members in by_count.values():
        group, fallback = _group_geometry(config, draws, members)
        for g in fallback:
            reference(members[g])
        if fallback:
            keep = np.ones(len(members), dtype=bool)
            keep[fallback] = False
            group = _select(group, keep)
        if not group.members:
            continue
        timer.lap('sample')
        try:
            batch = _plan_group(config, group)
            solved = batch.solved
        except (SolverError, InfeasibleError, np.linalg.LinAlgError):
            batch, solved = None, np.zeros(len(group.members), dtype=bool)
        timer.lap('solve')
        for g in np.flatnonzero(~solved).tolist():
            reference(group.members[g])
        if batch is None or not solved.any():
            continue
        runs.append(_run_group(config, seed, indices, draws, rngs, _select(group, solved),
                               _select_batch(batch, solved), results, timer))
    # A group run stops before projection when it has plans to fly (flight != 'plan'): the
    # plans of all groups are flown in one batched simulation, then every run finishes.
    waiting: list[tuple[Generator[_FlightRequest, list[_Flight], None], int]] = []
    plans: list[Any] = []
    times: list[np.ndarray] = []
    streams: list[np.random.Generator] = []
    for run in runs:
        try:
            request = next(run)
        except StopIteration:
            continue
        waiting.append((run, len(request[0])))
        plans += request[0]
        times += request[1]
        streams += request[2]
    flown = _fly_group(config, plans, times, streams) if waiting else []
    used = 0
    for run, count in waiting:
        with contextlib.suppress(StopIteration):
            run.send(flown[used:used + count])
        used += count
    assert all(r is not None for r in results)
    return results  # type: ignore[return-value]


def _select_batch(batch: Any, keep: np.ndarray) -> Any:
    if keep.all():
        return batch
    return type(batch)(batch.position_coefficients[keep], batch.yaw_coefficients[keep],
                       batch.segment_times_s[keep], batch.solved[keep])


def _run_group(config: SynthConfig, seed: int, indices: Sequence[int],
               draws: list[SceneDraws], rngs: list[np.random.Generator], group: _Group,
               batch: Any, results: list[TrajectoryRecord | Rejection | None],
               timer: _Timer) -> Generator[_FlightRequest, list[_Flight], None]:
    """Frame sampling, (flight), projection and checks of one solved group (see
    _generate_from_scene for the per-candidate order of the checks, kept here).

    A generator: with a simulated flight it yields ``(plans, t_s, rngs)`` once and expects
    the flown results sent back (see generate_batch); results land in ``results``.
    """
    checks = config.checks
    intr = config.camera.resolved_intrinsics
    times = group.times  # [G, S]
    segments = times.shape[1]
    breakpoints = np.zeros((len(times), segments + 1))
    np.cumsum(times, axis=1, out=breakpoints[:, 1:])
    if config.trajectory.continuous:
        t0, t1 = breakpoints[:, 1], breakpoints[:, -2]
    else:
        t0, t1 = np.zeros(len(times)), breakpoints[:, -1]
    frames = (np.floor((t1 - t0) * group.fps + 1e-9)).astype(np.intp) + 1
    ok = np.ones(len(times), dtype=bool)
    for g, (n, p) in enumerate(zip(frames.tolist(), group.members, strict=True)):
        index = indices[p]
        if n < checks.min_frames:
            results[p] = Rejection(index, seed, 'too_short', f'{n} frames')
            ok[g] = False
        elif n > checks.max_frames and checks.outside == 'reject':
            results[p] = Rejection(index, seed, 'too_long', f'{n} frames')
            ok[g] = False
    live = np.flatnonzero(ok)  # group rows still in play
    if not live.size:
        timer.lap('checks')
        return
    counts = frames[live]
    starts = np.zeros(len(live), dtype=np.intp)
    np.cumsum(counts[:-1], out=starts[1:])
    total = int(counts.sum())
    row = np.repeat(live, counts)  # [N] group row of every frame
    k = np.arange(total) - np.repeat(starts, counts)  # [N] frame number in its track
    t = t0[row] + k / group.fps[row]  # [N] s since the flight started
    segment = np.zeros(total, dtype=np.intp)
    for s in range(1, segments):
        segment += breakpoints[row, s] <= t
    duration = times[row, segment]
    tau = (t - breakpoints[row, segment]) / duration
    flat_segment = row * segments + segment  # [N] row of the stacked segment polynomials
    points = evaluate_gathered(batch.position_coefficients.reshape(-1, 8, 3), flat_segment,
                               tau, duration)  # [N, 3] m world
    static = config.camera.motion.mode == 'static'
    if static:
        rotations = group.rotation[row]  # [N, 3, 3]
    else:
        rotations = np.empty((total, 3, 3))
        for j, g in enumerate(live.tolist()):
            span = slice(starts[j], starts[j] + counts[j])
            scene = _scene_of(config, group, g, draws[group.members[g]])
            rotations[span] = scene.camera_rotations(t[span] - t0[g], points[span])
    camera_position = group.position[row]  # [N, 3]
    planned: np.ndarray | None = None
    flown_yaw: np.ndarray | None = None
    if config.flight != 'plan':
        fly = np.ones(len(live), dtype=bool)
        if checks.outside == 'reject':
            # Reject on the plan's own visibility first (see _generate_from_scene).
            _, pre_front, pre_visible = project_points_batched(intr, points, camera_position,
                                                               rotations)
            hidden = np.add.reduceat(~pre_visible, starts)
            behind = np.add.reduceat(~pre_front, starts)
            for j, g in enumerate(live.tolist()):
                if hidden[j]:
                    p = group.members[g]
                    reason = 'behind_camera' if behind[j] else 'left_image'
                    results[p] = Rejection(indices[p], seed, reason,
                                           'the planned trajectory leaves the view')
                    fly[j] = False
        planned = points.copy()
        flown_yaw = np.full(total, np.nan)
        spans = [slice(starts[j], starts[j] + counts[j]) for j in range(len(live))]
        chosen = np.flatnonzero(fly).tolist()
        # Handed to generate_batch, which flies the plans of all groups of the chunk together.
        flights = yield ([batch.trajectory(live[j]) for j in chosen],
                         [t[spans[j]] for j in chosen],
                         [rngs[group.members[live[j]]] for j in chosen])
        for j, flight in zip(chosen, flights, strict=True):
            p = group.members[live[j]]
            if isinstance(flight, InfeasibleError):
                results[p] = Rejection(indices[p], seed, 'infeasible_flight', str(flight))
                fly[j] = False
            else:
                points[spans[j]], flown_yaw[spans[j]] = flight
        if not fly.all():
            # Drop rejected tracks (their frames) before projecting.
            frame_keep = np.repeat(fly, counts)
            live, counts, k = live[fly], counts[fly], k[frame_keep]
            row, t, tau = row[frame_keep], t[frame_keep], tau[frame_keep]
            flat_segment, duration = flat_segment[frame_keep], duration[frame_keep]
            points, planned = points[frame_keep], planned[frame_keep]
            flown_yaw = flown_yaw[frame_keep]
            rotations, camera_position = rotations[frame_keep], camera_position[frame_keep]
            starts = np.zeros(len(live), dtype=np.intp)
            np.cumsum(counts[:-1], out=starts[1:])
            total = int(counts.sum())
            if not live.size:
                timer.lap('solve')
                return
    timer.lap('solve')

    uv, in_front, visible = project_points_batched(intr, points, camera_position, rotations)
    timer.lap('projection')

    finite = np.isfinite(points).all(axis=1)
    if flown_yaw is not None:
        finite &= np.isfinite(flown_yaw)
    bad = np.add.reduceat(~finite, starts).tolist()
    hidden = np.add.reduceat(~visible, starts).tolist()
    behind = np.add.reduceat(~in_front, starts).tolist()
    z_min = np.minimum.reduceat(points[:, 2], starts).tolist()
    step = np.zeros(total)
    du = np.diff(uv, axis=0)
    step[1:] = np.sqrt(du[:, 0] * du[:, 0] + du[:, 1] * du[:, 1])
    step[starts] = 0.0  # the first frame of a track has no step
    step_max = np.maximum.reduceat(step, starts).tolist()
    accepted: list[tuple[int, int, int, float]] = []  # (live row j, first frame, stop, t0)
    for j, g in enumerate(live.tolist()):
        p = group.members[g]
        index = indices[p]
        n = int(counts[j])
        first, stop = int(starts[j]), int(starts[j]) + n
        offset = float(t0[g])
        if bad[j]:
            results[p] = Rejection(index, seed, 'non_finite', 'trajectory evaluated to NaN or inf')
            continue
        z, largest = z_min[j], step_max[j]
        if hidden[j]:
            if checks.outside == 'reject':
                if behind[j]:
                    results[p] = Rejection(index, seed, 'behind_camera',
                                           f'{behind[j]} of {n} frames')
                else:
                    results[p] = Rejection(index, seed, 'left_image',
                                           f'{hidden[j]} of {n} frames outside the image')
                continue
            mask = visible[first:stop]
            run_start, run_stop = _longest_run(mask)
            reason = 'behind_camera' if not in_front[first + int(mask.argmin())] else 'left_image'
            if run_stop - run_start < checks.min_frames:
                results[p] = Rejection(index, seed, reason,
                                       f'longest visible run {run_stop - run_start} frames')
                continue
            offset += run_start / float(group.fps[g])
            first, stop = first + run_start, first + run_stop
            n = stop - first
            z = float(points[first:stop, 2].min())
            largest = float(step[first + 1:stop].max()) if n > 1 else 0.0
        if n > checks.max_frames:
            results[p] = Rejection(index, seed, 'too_long', f'{n} frames')
            continue
        if checks.min_altitude_m is not None and z < checks.min_altitude_m:
            results[p] = Rejection(index, seed, 'below_ground', f'z down to {z:.2f} m')
            continue
        if largest > checks.max_step_px:
            results[p] = Rejection(index, seed, 'pixel_step', f'{largest:.1f} px in one frame')
            continue
        accepted.append((j, first, stop, offset))
    if not accepted:
        timer.lap('checks')
        return
    if flown_yaw is None:
        kept = np.concatenate([np.arange(a, b) for _, a, b, _ in accepted])
        yaw = np.empty(total)
        yaw[kept] = evaluate_gathered(batch.yaw_coefficients.reshape(-1, 4, 1),
                                      flat_segment[kept], tau[kept], duration[kept])[:, 0]
    else:
        yaw = flown_yaw
    for j, first, stop, offset in accepted:
        g = int(live[j])
        p = group.members[g]
        n = stop - first
        fps = float(group.fps[g])
        span = slice(first, stop)
        rotation = (np.broadcast_to(group.rotation[g], (n, 3, 3)).copy() if static
                    else rotations[span].copy())
        results[p] = TrajectoryRecord(
            index=indices[p], seed=seed, fps=fps, stamps_s=np.arange(n) / fps,
            track_uv=uv[span].copy(), intrinsics=intr,
            camera_position_world=np.broadcast_to(group.position[g], (n, 3)).copy(),
            camera_rotation_world_from_camera=rotation, points_world=points[span].copy(),
            yaw_rad=yaw[span].copy(), waypoints_world=group.waypoints[g].copy(),
            segment_times_s=group.times[g].copy(), speed_mps=float(group.speed[g]),
            time_offset_s=offset,
            planned_points_world=planned[span].copy() if planned is not None else None)
    timer.lap('checks')


def _fly_group(config: SynthConfig, trajectories: list[Any], t_s: list[np.ndarray],
               rngs: list[np.random.Generator]
               ) -> list[_Flight]:
    """Fly a group's plans: one batched simulation when the model has a batch form."""
    if not trajectories:
        return []
    batched = _flight_batch_model(config.flight)
    if batched is not None:
        return batched(trajectories, t_s)
    model = _flight_model(config.flight)
    out: list[_Flight] = []
    for trajectory, times, rng in zip(trajectories, t_s, rngs, strict=True):
        try:
            out.append(model(trajectory, times, rng))
        except InfeasibleError as exc:
            out.append(exc)
    return out


def generate_chunk(config: SynthConfig, seed: int, start: int, stop: int
                   ) -> list[TrajectoryRecord | Rejection]:
    """Candidates ``start .. stop - 1`` in order (the unit of work of a worker process)."""
    return generate_batch(config, seed, range(start, stop))


def _generate_chunk_packed(config: SynthConfig, seed: int, start: int, stop: int
                           ) -> list[Rejection | tuple[Any, ...]]:
    """:func:`generate_chunk` in a worker: records travel without their per-frame copies of
    a constant camera pose (most of a record's bytes; pickling them made 2 workers slower
    than 1), and :func:`_unpack` restores them bit for bit."""
    out: list[Rejection | tuple[Any, ...]] = []
    for r in generate_chunk(config, seed, start, stop):
        if isinstance(r, Rejection):
            out.append(r)
            continue
        R = r.camera_rotation_world_from_camera
        constant = bool((R[0] == R).all()) and bool(
            (r.camera_position_world == r.camera_position_world[0]).all())
        fields = {k: v for k, v in vars(r).items()}
        if constant:
            fields['camera_rotation_world_from_camera'] = R[0]
            fields['camera_position_world'] = r.camera_position_world[0]
        out.append((constant, fields))
    return out


def _unpack(item: Rejection | tuple[Any, ...]) -> TrajectoryRecord | Rejection:
    if isinstance(item, Rejection):
        return item
    constant, fields = item
    if constant:
        n = len(fields['stamps_s'])
        fields['camera_rotation_world_from_camera'] = np.broadcast_to(
            fields['camera_rotation_world_from_camera'], (n, 3, 3)).copy()
        fields['camera_position_world'] = np.broadcast_to(
            fields['camera_position_world'], (n, 3)).copy()
    return TrajectoryRecord(**fields)


def _chunk_bounds(chunk_size: int) -> Iterator[tuple[int, int]]:
    """Consecutive ``[start, stop)`` candidate ranges, growing from 16 up to ``chunk_size``.

    Small first chunks keep small runs from computing far more candidates than they need;
    the bounds do not affect the result, only how the work is cut.
    """
    start, size = 0, min(16, chunk_size)
    while True:
        yield start, start + size
        start += size
        size = min(2 * size, chunk_size)


_BLAS_LIMIT: Any = None  # keeps the worker's threadpoolctl limit alive


def _init_worker(parent_pid: int) -> None:
    """Tie a worker process to its parent and pin BLAS/OpenMP to one thread.

    The worker dies with the parent (SIGKILL, SIGTERM or SIGINT of the parent) and ignores
    SIGINT itself: :func:`uav_synth.workers.bind_to_parent`.

    The batched solves are many small LAPACK calls; with several workers a multi-threaded
    BLAS oversubscribes the cores (2 workers were slower than 1). A forked worker has
    already loaded OpenBLAS, so the environment variables only reach libraries loaded later
    (and spawned children); threadpoolctl changes the loaded library's thread count.
    """
    global _BLAS_LIMIT
    bind_to_parent(parent_pid)
    for name in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
        os.environ[name] = '1'
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # optional: without it only later-loaded libraries are pinned
        logger.debug('threadpoolctl not installed: BLAS threads of the worker not limited')
        return
    _BLAS_LIMIT = threadpool_limits(limits=1)


def _kill_pool(pool: ProcessPoolExecutor) -> None:
    """Stop ``pool`` now: cancel its queued tasks and SIGKILL its workers mid-task.

    For an interrupted run (Ctrl-C), which should not wait for the chunks in progress.
    ``ProcessPoolExecutor.shutdown`` cannot do this before Python 3.14 (``kill_workers``),
    hence the private attributes, each used only if present. After the workers are gone the
    parent's end of the result pipe is closed, so that the pool's manager thread sees the end
    of the pipe rather than waiting forever for the rest of a result a worker was killed
    while sending (the interpreter joins that thread at exit).
    """
    processes = list((getattr(pool, '_processes', None) or {}).values())
    results = getattr(pool, '_result_queue', None)
    pool.shutdown(wait=False, cancel_futures=True)
    kill_processes(processes)
    writer = getattr(results, '_writer', None)
    if writer is not None:
        with contextlib.suppress(OSError):
            writer.close()
    # Let the manager thread finish closing the pool's pipes now: the interpreter's exit hook
    # wakes it through one of them, and racing its close gives an EBADF traceback at exit.
    manager = getattr(pool, '_executor_manager_thread', None)
    if manager is not None:
        manager.join(timeout=5.0)


def _chunks(config: SynthConfig, seed: int, workers: int, chunk_size: int
            ) -> Generator[list[TrajectoryRecord | Rejection], None, None]:
    """Results of consecutive chunks in index order, computed by ``workers`` processes.

    Closing the generator waits for the chunks in progress (a finished run); an exception
    thrown into it (see :func:`generate`) kills the workers at once (an interrupted run).
    """
    bounds = _chunk_bounds(chunk_size)
    if workers <= 1:
        for start, stop in bounds:
            yield generate_chunk(config, seed, start, stop)
        return
    pool = ProcessPoolExecutor(max_workers=workers, initializer=_init_worker,
                               initargs=(os.getpid(),))
    pending: list[Future[list[Rejection | tuple[Any, ...]]]] = []
    try:
        while True:
            # Keep a few chunks per worker queued so no worker idles between results.
            while len(pending) < 2 * workers:
                start, stop = next(bounds)
                pending.append(pool.submit(_generate_chunk_packed, config, seed, start, stop))
            yield [_unpack(item) for item in pending.pop(0).result()]
    except GeneratorExit:
        for future in pending:
            future.cancel()
        pool.shutdown(wait=True)
        raise
    except BaseException:
        _kill_pool(pool)
        raise


@contextlib.contextmanager
def _stopped_on_error(stream: Generator[Any, None, None]) -> Iterator[None]:
    """On an exception in the block (Ctrl-C while records are handled), throw it into the
    suspended ``stream`` first, so that it kills its workers instead of waiting for them."""
    try:
        yield
    except BaseException as exc:
        with contextlib.suppress(BaseException):
            stream.throw(exc)
        raise


def generate(config: SynthConfig, count: int, seed: int, workers: int = 1, *,
             progress: bool = False, max_candidates: int | None = None,
             chunk_size: int = CHUNK_SIZE,
             on_accept: Callable[[int], None] | None = None) -> GenerationResult:
    """Generate ``count`` accepted trajectories (candidates ``0, 1, 2, ...`` in order).

    Args:
        config: The generator configuration.
        count: Accepted trajectories wanted.
        seed: The run's seed.
        workers: Worker processes (1 = in this process). The result does not depend on it.
        progress: Show a tqdm progress bar of accepted trajectories.
        max_candidates: Give up after this many candidates (default ``max(10000, 200 count)``).
        chunk_size: Candidates per task.
        on_accept: Called with the number accepted so far (for callers with their own UI).

    Raises:
        GenerationError: If fewer than ``count`` are accepted within ``max_candidates``.
    """
    require(int(count) == count and count >= 0, 'count', count, 'a non-negative integer')
    require(int(workers) == workers and workers >= 1, 'workers', workers, 'a positive integer')
    require(int(seed) == seed and seed >= 0, 'seed', seed, 'a non-negative integer')
    limit = max_candidates if max_candidates is not None else max(10_000, 200 * count)
    records: list[TrajectoryRecord] = []
    reasons: Counter[str] = Counter()
    failures: list[str] = []
    candidates = 0
    if count == 0:
        return GenerationResult(records, 0, {})
    if config.flight != 'plan':
        _flight_model(config.flight)  # fail before starting workers
    bar = tqdm(total=count, unit='traj', desc='generate', disable=not progress)
    stream = _chunks(config, int(seed), int(workers), chunk_size)
    with bar, contextlib.closing(stream), _stopped_on_error(stream):
        for result in (r for chunk in stream for r in chunk):
            if candidates >= limit:
                break
            candidates += 1
            if isinstance(result, Rejection):
                reasons[result.reason] += 1
                if result.reason == 'solver_failed' and len(failures) < 10:
                    failures.append(result.detail)
                continue
            records.append(result)
            bar.update(1)
            if on_accept is not None:
                on_accept(len(records))
            if len(records) == count:
                break
    if len(records) < count:
        summary = ', '.join(f'{k}={v}' for k, v in reasons.most_common())
        msg = (f'only {len(records)} of {count} trajectories accepted after {candidates} '
               f'candidates (seed {seed}); rejections: {summary or "none"}')
        raise GenerationError(msg)
    return GenerationResult(records, candidates, dict(reasons), failures)
