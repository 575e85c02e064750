"""One batch of candidates through the pipeline: sample -> plan -> (fly) -> project -> check.

:func:`generate_batch` takes candidates through the stages of :mod:`uav_synth.pipeline`:
draws per candidate and scene geometry per group of equal waypoint count
(:mod:`~uav_synth.pipeline.sampling`), one stacked minimum-snap solve per group, frame
sampling, an optional PD-flown quadrotor and the projection (:mod:`~uav_synth.pipeline.stages`),
then the sanity checks (:mod:`~uav_synth.pipeline.checks`). A candidate that fails a check is
a :class:`Rejection` with a reason from :data:`REJECTION_REASONS`. :func:`generate_one` is the
batch of one.

Every stage is per candidate (candidate ``i`` of a run with seed ``s`` draws from
``SeedSequence([s, i])``), so a candidate's outcome does not depend on the batch it is in.

Flight: ``SynthConfig.flight`` is ``plan`` (the planned trajectory is the flight, as in the
paper) or ``pd``: the plans of a batch that stay in view are flown together in one batched
simulation, and the record then also carries ``planned_points_world``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from uav_synth.errors import InfeasibleError, SolverError
from uav_synth.pipeline import checks as check
from uav_synth.pipeline.config import (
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
from uav_synth.records import RecordArrays, TrajectoryRecord, offsets_of, ranges
from uav_synth.scene import SceneDraws

logger = logging.getLogger(__name__)

# The outcome of each candidate of a batch: its row in the batch's RecordArrays, or why not.
Outcomes = list[int | Rejection]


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
    results: list[Rejection | None]  # None: accepted (or not judged yet)
    timer: _Timer
    accepted: list[tuple[np.ndarray, RecordArrays]]  # (batch positions, their records)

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
    record is the one :func:`~uav_synth.pipeline.run.generate` accepts for this (seed, index),
    bit for bit."""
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
    outcomes, records = run_batch(config, seed, indices, timings)
    return [o if isinstance(o, Rejection) else records.record(o) for o in outcomes]


def run_batch(config: SynthConfig, seed: int, indices: Sequence[int],
              timings: dict[str, float] | None = None) -> tuple[Outcomes, RecordArrays]:
    """:func:`generate_batch` as the outcome of each candidate (its row in the returned
    records, in candidate order, or its Rejection) and the accepted records' arrays."""
    timer = _Timer(timings)
    draws = draw_candidates(config, seed, indices)
    timer.lap('draw')
    run = _Batch(config, seed, indices, draws, [None] * len(draws), timer, [])
    timer.lap('sample')
    framed = [f for members in groups_by_waypoint_count(draws)
              if (f := _plan_and_frame(run, members)) is not None]
    if config.flight != 'plan':
        framed = _fly(run, framed)
    for f in framed:
        _project_and_check(run, f)
    if run.accepted:
        positions = np.concatenate([p for p, _ in run.accepted])
        order = np.argsort(positions, kind='stable')
        records = RecordArrays.concatenate([r for _, r in run.accepted]).take(order)
        row_of = dict(zip(positions[order].tolist(), range(len(order)), strict=True))
    else:
        records, row_of = RecordArrays.empty(), {}
    outcomes: Outcomes = []
    for p, result in enumerate(run.results):
        outcomes.append(result if result is not None else row_of[p])
    timer.lap('checks')
    return outcomes, records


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
    run.timer.lap('plan')
    for g in np.flatnonzero(~solved).tolist():
        run.solver_failed(group.members[g], message)
    if plans is None or not solved.any():
        return None
    group, plans = group.select(solved), select_plans(plans, solved)
    t0, frames = t0[solved], frames[solved]
    if config.checks.outside == 'reject' and config.camera.motion.mode == 'static':
        seen = _sampled_frames_in_view(run, group, plans, t0, frames)
        run.timer.lap('view')
        group, plans = group.select(seen), select_plans(plans, seen)
        t0, frames = t0[seen], frames[seen]
        if not group.members:
            run.timer.lap('solve')
            return None
    tracks = frame_tracks(config, group, run.draws, plans, np.arange(len(group.members)), t0,
                          frames)
    run.timer.lap('solve')
    return _Framed(group, plans, tracks, t0)


def _out_of_view_counts(config: SynthConfig, tracks: Tracks) -> tuple[list[int], list[int]]:
    """Per track of ``tracks``: its frames out of view, and its frames behind the camera."""
    _, in_front, visible = project_tracks(config, tracks)
    return (np.add.reduceat(~visible, tracks.starts).tolist(),
            np.add.reduceat(~in_front, tracks.starts).tolist())


# Frames between the samples of the first visibility pass (see _sampled_frames_in_view).
VIEW_SAMPLE_EVERY = 8


def _sampled_frames_in_view(run: _Batch, group: Group, plans: Any, t0: np.ndarray,
                            frames: np.ndarray) -> np.ndarray:
    """``[G]`` whether every ``VIEW_SAMPLE_EVERY``-th frame of each plan is in view; the
    others are rejected here, before their frames are all sampled (``outside: reject`` and a
    static camera only).

    Two thirds of the candidates of the paper's scenes leave the image, mostly for many frames:
    these are rejected on an eighth of their frames. The frames sampled here have the values
    the full sampling gives them, so a candidate is accepted or rejected as if every frame had
    been checked; only the reason of a rejection here (``behind_camera`` if one of the sampled
    frames is behind the camera, else ``left_image``) is from the sampled frames alone.
    """
    sampled = frame_tracks(run.config, group, run.draws, plans, np.arange(len(group.members)),
                           t0, frames, every=VIEW_SAMPLE_EVERY)
    hidden, behind = _out_of_view_counts(run.config, sampled)
    seen = np.ones(len(group.members), dtype=bool)
    for g in np.flatnonzero(hidden).tolist():
        run.reject(group.members[g], check.out_of_view(hidden[g], behind[g],
                                                       int(sampled.counts[g]), sampled=True))
        seen[g] = False
    return seen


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
            hidden, behind = _out_of_view_counts(run.config, tr)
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
    if kept:
        run.accepted.append(_kept_records(run, framed, kept, uv))
    run.timer.lap('checks')


def _kept_records(run: _Batch, framed: _Framed, kept: list[tuple[int, check.Kept]],
                  uv: np.ndarray) -> tuple[np.ndarray, RecordArrays]:
    """``(batch positions [K], records)`` of the group's tracks whose frames ``kept`` passed
    every check (a static camera's pose stored once per record)."""
    group, tracks, config = framed.group, framed.tracks, run.config
    g = tracks.live[[j for j, _ in kept]]  # [K] group rows
    first = np.array([k.first for _, k in kept], dtype=np.intp)
    counts = np.array([k.stop - k.first for _, k in kept], dtype=np.intp)
    frames = ranges(first, counts)  # [F] the kept frames
    yaw = (planned_yaw(framed.plans, tracks, frames) if tracks.flown_yaw_rad is None
           else tracks.flown_yaw_rad)
    static = config.camera.motion.mode == 'static'
    rows = np.repeat(g, counts)
    offsets = offsets_of(counts)
    planned = tracks.planned_points_world
    m = group.waypoints.shape[1]
    positions = np.array([group.members[r] for r in g.tolist()], dtype=np.intp)
    records = RecordArrays({
        'index': np.asarray(run.indices, dtype=np.int64)[positions],
        'seed': np.full(len(g), run.seed, dtype=np.int64),
        'fps': group.fps[g], 'speed_mps': group.speed[g],
        'time_offset_s': framed.t0[g] + np.array([k.skipped_s for _, k in kept]),
        'intrinsics': np.tile(config.camera.resolved_intrinsics.as_array(), (len(g), 1)),
        'has_planned': np.full(len(g), planned is not None),
        'frame_offsets': offsets,
        'pose_offsets': np.arange(len(g) + 1, dtype=np.int64) if static else offsets,
        'waypoint_offsets': np.arange(len(g) + 1, dtype=np.int64) * m,
        'track_uv': uv[frames],
        'points_world': tracks.points_world[frames].astype(np.float32),
        'yaw_rad': yaw[frames].astype(np.float32),
        'camera_position_world': (group.position[g] if static
                                  else group.position[rows]).astype(np.float32),
        'camera_rotation_world_from_camera': (group.rotation[g] if static
                                              else tracks.rotations[frames]).astype(np.float32),
        'planned_points_world': (planned[frames] if planned is not None
                                 else np.zeros((0, 3))).astype(np.float32),
        'waypoints_world': group.waypoints[g].reshape(-1, 3),
        'segment_times_s': group.times[g].reshape(-1),
    })
    return positions, records
