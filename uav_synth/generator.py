"""Synthetic trajectory generation: sample a scene, plan a minimum-snap flight, project, check.

One candidate (``generate_one``) follows the paper's pipeline: draw the camera and waypoints
(:mod:`uav_synth.scene`), allocate segment times from a sampled speed, plan the flat outputs
(position: minimum snap, yaw: minimum acceleration) through
:func:`uav_synth.optimization.plan_flat_trajectory`, sample at the camera frame rate, project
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
import time
from collections import Counter
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from tqdm import tqdm

from uav_synth.camera import project_world
from uav_synth.configuration import require
from uav_synth.dataset import TrajectoryRecord
from uav_synth.errors import InfeasibleError, SolverError, UavSynthError
from uav_synth.scene import CameraConfig, Scene, TrajectoryConfig, sample_scene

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
    from uav_synth.optimization import BoundaryCondition

    return BoundaryCondition.rest(), BoundaryCondition.free()


def _boundary(velocity_world: np.ndarray | None) -> Any:
    """The optimisation core's boundary condition for a fixed (or free) velocity."""
    from uav_synth.optimization import BoundaryCondition

    rest, free = _fixed_boundaries()
    if velocity_world is None:
        return free
    if not velocity_world.any():
        return rest
    return BoundaryCondition.moving(velocity_world)


def _plan(scene: Scene) -> tuple[Any, np.ndarray]:
    """Plan the flat outputs through the scene's waypoints; returns (trajectory, times_s)."""
    from uav_synth.optimization import plan_flat_trajectory
    from uav_synth.timing import allocate_segment_times

    times = np.asarray(allocate_segment_times(scene.waypoints_world, scene.speed_mps),
                       dtype=np.float64) / scene.segment_speed_factor
    trajectory = plan_flat_trajectory(scene.waypoints_world, times, yaw_rad=scene.yaw_rad,
                                      start=_boundary(scene.start_velocity_world),
                                      end=_boundary(scene.end_velocity_world))
    return trajectory, times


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


def generate_chunk(config: SynthConfig, seed: int, start: int, stop: int
                   ) -> list[TrajectoryRecord | Rejection]:
    """Candidates ``start .. stop - 1`` in order (the unit of work of a worker process)."""
    return [generate_one(config, seed, i) for i in range(start, stop)]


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


def _chunks(config: SynthConfig, seed: int, workers: int, chunk_size: int
            ) -> Iterator[list[TrajectoryRecord | Rejection]]:
    """Results of consecutive chunks in index order, computed by ``workers`` processes."""
    bounds = _chunk_bounds(chunk_size)
    if workers <= 1:
        for start, stop in bounds:
            yield generate_chunk(config, seed, start, stop)
        return
    with ProcessPoolExecutor(max_workers=workers) as pool:
        pending: list[Future[list[TrajectoryRecord | Rejection]]] = []
        try:
            while True:
                # Keep a few chunks per worker queued so no worker idles between results.
                while len(pending) < 2 * workers:
                    start, stop = next(bounds)
                    pending.append(pool.submit(generate_chunk, config, seed, start, stop))
                yield pending.pop(0).result()
        finally:
            for future in pending:
                future.cancel()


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
    with bar, contextlib.closing(stream):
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
