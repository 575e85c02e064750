"""The batched synthesis pipeline: sample -> plan -> (fly) -> project -> check, and the runs.

:func:`generate_batch` takes candidates through the stages of :mod:`uav_synth.pipeline`:
draws per candidate and scene geometry per group of equal waypoint count
(:mod:`~uav_synth.pipeline.sampling`), one stacked minimum-snap solve per group, frame
sampling, an optional PD-flown quadrotor and the projection (:mod:`~uav_synth.pipeline.stages`),
then the sanity checks (:mod:`~uav_synth.pipeline.checks`). A candidate that fails a check is
a :class:`Rejection` with a reason from :data:`REJECTION_REASONS`. :func:`generate_one` is the
batch of one.

Reproducibility: candidate ``i`` of a run with seed ``s`` always draws from
``SeedSequence([s, i])``, every stage is per candidate, and :func:`generate` accepts
candidates in index order, so the accepted set and its bytes do not depend on the worker
count, the chunking or the batch composition.

Flight: ``SynthConfig.flight`` is ``plan`` (the planned trajectory is the flight, as in the
paper) or ``pd``: the plans of a batch that stay in view are flown together in one batched
simulation, and the record then also carries ``planned_points_world``.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections import Counter
from collections.abc import Callable, Generator, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
from tqdm import tqdm

from uav_common.configuration import require
from uav_synth.dataset import TrajectoryRecord
from uav_synth.errors import InfeasibleError, SolverError
from uav_synth.pipeline import checks as check
from uav_synth.pipeline.config import (
    GenerationError,
    GenerationResult,
    Rejection,
    SynthConfig,
)
from uav_synth.pipeline.sampling import (
    Group,
    draw_candidates,
    group_geometry,
    groups_by_waypoint_count,
)
from uav_synth.pipeline.stages import (
    Tracks,
    flight_window,
    fly_plans,
    frame_tracks,
    plan_group,
    planned_yaw,
    project_tracks,
    select_plans,
    with_flights,
)
from uav_synth.scene import SceneDraws, import_motion_models
from uav_synth.workers import bind_to_parent, kill_processes

logger = logging.getLogger(__name__)

# Candidates per task sent to a worker: large enough to amortise pickling, small enough that
# the last chunk does not waste much work past the requested count.
CHUNK_SIZE = 256
# An accepted candidate travels as its record's fields with one camera pose for a static
# camera (see _record_fields) until it is built into a TrajectoryRecord.
_Fields = dict[str, Any]
_Results = list[_Fields | Rejection | None]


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


@dataclass
class _Batch:
    """What one generate_batch call shares between its stages."""

    config: SynthConfig
    seed: int
    indices: Sequence[int]
    draws: list[SceneDraws]
    results: _Results
    timer: _Timer

    def reject(self, p: int, failure: check.Failure) -> None:
        self.results[p] = Rejection(self.indices[p], self.seed, failure.reason, failure.detail)

    def solver_failed(self, p: int, message: str) -> None:
        detail = f'candidate index={self.indices[p]} seed={self.seed}: {message}'
        logger.debug('solver failure: %s', detail)
        self.results[p] = Rejection(self.indices[p], self.seed, 'solver_failed', detail)


@dataclass
class _Framed:
    """A group with its plans and the frames of its live tracks."""

    group: Group
    plans: Any  # FlatTrajectoryBatch, one row per group member
    tracks: Tracks
    t0: np.ndarray  # [G] s, flight time of each member's first kept frame


def generate_one(config: SynthConfig, seed: int, index: int, *,
                 timings: dict[str, float] | None = None) -> TrajectoryRecord | Rejection:
    """Candidate ``index`` of the run with ``seed``: :func:`generate_batch` of one, so the
    record is the one :func:`generate` accepts for this (seed, index), bit for bit."""
    return generate_batch(config, seed, [index], timings=timings)[0]


def generate_batch(config: SynthConfig, seed: int, indices: Sequence[int], *,
                   timings: dict[str, float] | None = None
                   ) -> list[TrajectoryRecord | Rejection]:
    """Candidates ``indices`` of the run with ``seed``, in that order.

    Args:
        config: The generator configuration.
        seed: The run's seed.
        indices: Candidate indices; candidate ``i`` draws from ``SeedSequence([seed, i])``.
        timings: If given, seconds per stage (sample, solve, flight, projection, checks) are
            added to it (for the benchmark).

    Returns:
        Per candidate the accepted record or the Rejection saying why not.
    """
    return [r if isinstance(r, Rejection) else _build(r)
            for r in _run_batch(config, seed, indices, timings)]


def _run_batch(config: SynthConfig, seed: int, indices: Sequence[int],
               timings: dict[str, float] | None) -> list[_Fields | Rejection]:
    """:func:`generate_batch` with the accepted candidates as record fields."""
    timer = _Timer(timings)
    draws = draw_candidates(config, seed, indices)
    run = _Batch(config, seed, indices, draws, [None] * len(draws), timer)
    timer.lap('sample')
    framed = [f for members in groups_by_waypoint_count(draws)
              if (f := _plan_and_frame(run, members)) is not None]
    if config.flight != 'plan':
        framed = _fly(run, framed)
    for f in framed:
        _project_and_check(run, f)
    assert all(r is not None for r in run.results)
    return run.results  # type: ignore[return-value]


def _plan_and_frame(run: _Batch, members: list[int]) -> _Framed | None:
    """Geometry, plan and frames of one group; rejections land in ``run.results``."""
    config = run.config
    group = group_geometry(config, run.draws, members)
    degenerate = np.asarray(~(group.times > 0).all(axis=1))  # a repeated waypoint: no time
    for g in np.flatnonzero(degenerate).tolist():
        run.solver_failed(group.members[g], 'ConfigError: a zero-length segment')
    if degenerate.any():
        group = group.select(~degenerate)
    # The frame count needs only the segment times: reject on it before solving.
    t0, frames = flight_window(config, group)
    ok = np.ones(len(group.members), dtype=bool)
    for g, n in enumerate(frames.tolist()):
        failure = check.frame_count(n, config.checks)
        if failure is not None:
            run.reject(group.members[g], failure)
            ok[g] = False
    group, t0, frames = group.select(ok), t0[ok], frames[ok]
    run.timer.lap('sample')
    if not group.members:
        return None
    try:
        plans = plan_group(config, group)
        solved = plans.solved
    except (SolverError, InfeasibleError, np.linalg.LinAlgError) as exc:
        plans, solved = None, np.zeros(len(group.members), dtype=bool)
        message = f'{type(exc).__name__}: {exc}'
    else:
        message = 'SolverError: the reduced problem is not positive definite'
    run.timer.lap('solve')
    for g in np.flatnonzero(~solved).tolist():
        run.solver_failed(group.members[g], message)
    if plans is None or not solved.any():
        return None
    group, plans = group.select(solved), select_plans(plans, solved)
    t0, frames = t0[solved], frames[solved]
    tracks = frame_tracks(config, group, run.draws, plans, np.arange(len(group.members)), t0,
                          frames)
    run.timer.lap('solve')
    return _Framed(group, plans, tracks, t0)


def _fly(run: _Batch, framed: list[_Framed]) -> list[_Framed]:
    """Fly the plans of every group in one batched simulation; returns the groups with their
    flown tracks (tracks that were not flown or could not be flown are rejected)."""
    chosen: list[np.ndarray] = []
    plans: list[Any] = []
    times: list[np.ndarray] = []
    for f in framed:
        tr, members = f.tracks, f.group.members
        fly = np.ones(len(tr.live), dtype=bool)
        if run.config.checks.outside == 'reject':
            _, front, visible = project_tracks(run.config, tr)
            hidden = np.add.reduceat(~visible, tr.starts).tolist()
            behind = np.add.reduceat(~front, tr.starts).tolist()
            for j, g in enumerate(tr.live.tolist()):
                failure = check.planned_view(hidden[j], behind[j])
                if failure is not None:
                    run.reject(members[g], failure)
                    fly[j] = False
        spans = tr.spans()
        for j in np.flatnonzero(fly).tolist():
            plans.append(f.plans.trajectory(tr.live[j]))
            times.append(tr.t_s[spans[j]])
        chosen.append(fly)
    flights = fly_plans(run.config.flight, plans, times)
    out, used = [], 0
    for f, fly in zip(framed, chosen, strict=True):
        mine = flights[used:used + int(fly.sum())]
        used += len(mine)
        flown = with_flights(f.tracks, fly, mine)
        for j, flight in zip(np.flatnonzero(fly).tolist(), mine, strict=True):
            if isinstance(flight, InfeasibleError):  # beyond thrust/tilt/rate: never flown
                run.reject(f.group.members[f.tracks.live[j]],
                           check.Failure('infeasible_flight', str(flight)))
                fly[j] = False
        if fly.any():
            out.append(_Framed(f.group, f.plans, flown.keep(fly), f.t0))
    run.timer.lap('flight')
    return out


def _project_and_check(run: _Batch, framed: _Framed) -> None:
    """Project a group's tracks, check them and write their records or rejections."""
    config, tracks, group = run.config, framed.tracks, framed.group
    uv, in_front, visible = project_tracks(config, tracks)
    run.timer.lap('projection')
    finite = np.isfinite(tracks.points_world).all(axis=1)
    if tracks.flown_yaw_rad is not None:
        finite &= np.isfinite(tracks.flown_yaw_rad)
    stats = check.TrackStats.of(tracks.points_world, uv, in_front, visible, finite,
                                tracks.starts)
    verdicts = check.judge_tracks(config.checks, stats, tracks.starts, tracks.counts,
                                  tracks.points_world, in_front, visible,
                                  group.fps[tracks.live])
    kept: list[tuple[int, check.Kept]] = []
    for j, verdict in enumerate(verdicts):
        if isinstance(verdict, check.Failure):
            run.reject(group.members[tracks.live[j]], verdict)
        else:
            kept.append((j, verdict))
    if not kept:
        run.timer.lap('checks')
        return
    if tracks.flown_yaw_rad is None:
        frames = np.concatenate([np.arange(k.first, k.stop) for _, k in kept])
        yaw = planned_yaw(framed.plans, tracks, frames)
    else:
        yaw = tracks.flown_yaw_rad
    for j, k in kept:
        g = int(tracks.live[j])
        p = group.members[g]
        run.results[p] = _record_fields(run, framed, g, k, uv, yaw)
    run.timer.lap('checks')


def _record_fields(run: _Batch, framed: _Framed, g: int, kept: check.Kept, uv: np.ndarray,
                   yaw: np.ndarray) -> _Fields:
    """The record fields of group row ``g`` whose frames ``kept`` passed every check; a
    static camera's pose is given once (``[3, 3]``, ``[3]``) instead of per frame."""
    group, tracks = framed.group, framed.tracks
    n = kept.stop - kept.first
    fps = float(group.fps[g])
    span = slice(kept.first, kept.stop)
    rotation = (group.rotation[g].copy() if run.config.camera.motion.mode == 'static'
                else tracks.rotations[span].copy())
    planned = tracks.planned_points_world
    return dict(
        index=run.indices[group.members[g]], seed=run.seed, fps=fps,
        stamps_s=np.arange(n) / fps, track_uv=uv[span].copy(),
        intrinsics=run.config.camera.resolved_intrinsics,
        camera_position_world=group.position[g].copy(),
        camera_rotation_world_from_camera=rotation,
        points_world=tracks.points_world[span].copy(), yaw_rad=yaw[span].copy(),
        waypoints_world=group.waypoints[g].copy(), segment_times_s=group.times[g].copy(),
        speed_mps=float(group.speed[g]), time_offset_s=float(framed.t0[g]) + kept.skipped_s,
        planned_points_world=planned[span].copy() if planned is not None else None)


def _build(fields: _Fields) -> TrajectoryRecord:
    """The TrajectoryRecord of :func:`_record_fields`, the camera pose given for every frame."""
    n = len(fields['stamps_s'])
    rotation = fields['camera_rotation_world_from_camera']
    if rotation.ndim == 2:
        rotation = np.broadcast_to(rotation, (n, 3, 3)).copy()
    position = np.broadcast_to(fields['camera_position_world'], (n, 3)).copy()
    return TrajectoryRecord(**{**fields, 'camera_rotation_world_from_camera': rotation,
                               'camera_position_world': position})


def generate_chunk(config: SynthConfig, seed: int, start: int, stop: int
                   ) -> list[TrajectoryRecord | Rejection]:
    """Candidates ``start .. stop - 1`` in order (the unit of work of a worker process)."""
    return generate_batch(config, seed, range(start, stop))


def _generate_chunk_packed(config: SynthConfig, seed: int, start: int, stop: int
                           ) -> list[_Fields | Rejection]:
    """:func:`generate_chunk` in a worker: records travel as their fields, without the
    per-frame copies of a static camera's pose (most of a record's bytes; pickling them made
    2 workers slower than 1), and :func:`_unpack` builds the records in the parent."""
    return _run_batch(config, seed, range(start, stop), None)


def _unpack(item: _Fields | Rejection) -> TrajectoryRecord | Rejection:
    return item if isinstance(item, Rejection) else _build(item)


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
    pending: list[Future[list[_Fields | Rejection]]] = []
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


def _check_flight_model(mode: str) -> None:
    try:
        import uav_synth.flight  # noqa: F401
    except ImportError as exc:
        msg = f'flight={mode!r} needs uav_synth.flight, which is not available ({exc})'
        raise GenerationError(msg) from exc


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
        _check_flight_model(config.flight)  # fail before starting workers
    import_motion_models(config.camera.motion)  # before the workers fork, not mid-run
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
