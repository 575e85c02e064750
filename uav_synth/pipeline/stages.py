"""Plan, frame, fly and project stages of a group of candidates, in stacked numpy calls.

``plan_group`` solves the flat outputs of a whole :class:`~uav_synth.pipeline.sampling.Group`
(position: minimum snap, yaw: minimum acceleration) through
:func:`uav_synth.optimization.plan_flat_trajectories`; ``frame_tracks`` samples every plan at
its camera frame rate into one concatenation of frames (:class:`Tracks`); ``fly_plans`` hands
plans to the PD-flown quadrotor (``flight: pd``); ``project_tracks`` projects the frames. Each
operation is per candidate, so a candidate's frames do not depend on its batch.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from uav_synth.camera import project_world
from uav_synth.errors import InfeasibleError, SolverError
from uav_synth.mst.planning import BoundaryCondition, plan_flat_trajectories
from uav_synth.mst.polynomial import evaluate_gathered
from uav_synth.pipeline.config import PD_FLIGHT_RATE_HZ, SynthConfig
from uav_synth.pipeline.sampling import Group, scene_of
from uav_synth.scene import Scene, SceneDraws

# One flown plan, ``(points_world [T, 3] m, yaw_rad [T])``, or why it could not be flown.
Flight = tuple[np.ndarray, np.ndarray] | InfeasibleError


@functools.cache
def _boundary_template(mode: str) -> Any:
    """The optimisation core's boundary condition shared by a group (velocity overridden per
    candidate for ``sampled``; ``rest`` also stands for a sampled velocity of zero)."""
    if mode == 'rest':
        return BoundaryCondition.rest()
    if mode == 'free':
        return BoundaryCondition.free()
    return BoundaryCondition.moving((0.0, 0.0, 0.0))


def _plan_rows(group: Group, start_mode: str, end_mode: str) -> Any:
    return plan_flat_trajectories(
        group.waypoints, group.times, yaw_rad=group.yaw, start=_boundary_template(start_mode),
        end=_boundary_template(end_mode),
        start_velocity_mps=group.start_velocity if start_mode == 'sampled' else None,
        end_velocity_mps=group.end_velocity if end_mode == 'sampled' else None)


def plan_group(config: SynthConfig, group: Group) -> Any:
    """The batched plan of a group (a FlatTrajectoryBatch, one row per member).

    A sampled boundary velocity of zero is a rest condition (acceleration and jerk fixed too),
    so such members are planned apart with the rest template.

    Raises:
        SolverError, InfeasibleError, numpy.linalg.LinAlgError: As the optimisation core.
    """
    traj = config.trajectory
    modes = np.zeros((len(group.members), 2), dtype=np.int8)  # 0: configured, 1: rest
    for side, velocity in enumerate((group.start_velocity, group.end_velocity)):
        if velocity is not None:
            modes[:, side] = ~velocity.any(axis=1)
    patterns = modes[:, 0] * 2 + modes[:, 1]
    if not patterns.any():
        return _plan_rows(group, traj.start_velocity, traj.end_velocity)
    parts = {}
    for pattern in np.unique(patterns).tolist():
        rows = patterns == pattern
        parts[pattern] = (rows, _plan_rows(group.select(rows),
                                           'rest' if pattern & 2 else traj.start_velocity,
                                           'rest' if pattern & 1 else traj.end_velocity))
    first = next(iter(parts.values()))[1]
    fields = ('position_coefficients', 'yaw_coefficients', 'segment_times_s', 'solved')
    merged = {name: np.empty((len(patterns), *getattr(first, name).shape[1:]),
                             dtype=getattr(first, name).dtype) for name in fields}
    for rows, batch in parts.values():
        for name in fields:
            merged[name][rows] = getattr(batch, name)
    return type(first)(**merged)


def select_plans(batch: Any, keep: np.ndarray) -> Any:
    """The rows ``keep [B]`` of a FlatTrajectoryBatch."""
    if keep.all():
        return batch
    return type(batch)(batch.position_coefficients[keep], batch.yaw_coefficients[keep],
                       batch.segment_times_s[keep], batch.solved[keep])


def flight_window(config: SynthConfig, group: Group) -> tuple[np.ndarray, np.ndarray]:
    """``(t0 [G] s, frames [G])``: when the kept track starts and how many frames it has
    (a continuous flight keeps the time between its second and second-to-last waypoint)."""
    times = group.times
    breakpoints = np.zeros((len(times), times.shape[1] + 1))
    np.cumsum(times, axis=1, out=breakpoints[:, 1:])
    if config.trajectory.continuous:
        t0, t1 = breakpoints[:, 1], breakpoints[:, -2]
    else:
        t0, t1 = np.zeros(len(times)), breakpoints[:, -1]
    frames = (np.floor((t1 - t0) * group.fps + 1e-9)).astype(np.intp) + 1
    return t0, frames


@dataclass
class Tracks:
    """The frames of the live tracks of a group, concatenated (N frames, L tracks).

    Track ``j`` is group row ``live[j]``, frames ``starts[j] .. starts[j] + counts[j] - 1``.
    """

    live: np.ndarray  # [L] group rows
    counts: np.ndarray  # [L] frames per track
    starts: np.ndarray  # [L] first frame of each track
    t_s: np.ndarray  # [N] s since the flight started
    flat_segment: np.ndarray  # [N] row of the stacked segment polynomials
    tau: np.ndarray  # [N] normalised time in the segment
    duration_s: np.ndarray  # [N] duration of the segment, s
    points_world: np.ndarray  # [N, 3] m
    rotations: np.ndarray  # [N, 3, 3] world from camera
    camera_position: np.ndarray  # [N, 3] m
    planned_points_world: np.ndarray | None = None  # [N, 3] m (flown tracks)
    flown_yaw_rad: np.ndarray | None = None  # [N] rad (flown tracks)

    def spans(self) -> list[slice]:
        return [slice(a, a + n) for a, n in zip(self.starts.tolist(), self.counts.tolist(),
                                                strict=True)]

    def keep(self, fly: np.ndarray) -> Tracks:
        """The tracks where ``fly [L]`` is True (their frames in the same order)."""
        frames = np.repeat(fly, self.counts)
        values = {name: (value[frames] if isinstance(value, np.ndarray) else value)
                  for name, value in vars(self).items()
                  if name not in ('live', 'counts', 'starts')}
        counts = self.counts[fly]
        starts = np.zeros(len(counts), dtype=np.intp)
        np.cumsum(counts[:-1], out=starts[1:])
        values.update(live=self.live[fly], counts=counts, starts=starts)
        return Tracks(**values)


def frame_tracks(config: SynthConfig, group: Group, draws: Sequence[SceneDraws], batch: Any,
                 live: np.ndarray, t0: np.ndarray, frames: np.ndarray, every: int = 1
                 ) -> Tracks:
    """Sample the plans of group rows ``live`` at their frame times, with the camera pose of
    every frame (static, or the member's camera motion).

    ``every > 1`` samples only frames ``0, every, 2 every, ...`` (static cameras only: a moving
    camera's pose depends on all earlier frames), each with the values the full sampling gives
    it.
    """
    times = group.times  # [G, S]
    segments = times.shape[1]
    breakpoints = np.zeros((len(times), segments + 1))
    np.cumsum(times, axis=1, out=breakpoints[:, 1:])
    if every > 1 and config.camera.motion.mode != 'static':
        msg = 'frames of a moving camera can only be sampled all together'
        raise ValueError(msg)
    counts = (frames[live] - 1) // every + 1
    starts = np.zeros(len(live), dtype=np.intp)
    np.cumsum(counts[:-1], out=starts[1:])
    total = int(counts.sum())
    row = np.repeat(live, counts)  # [N] group row of every frame
    k = (np.arange(total) - np.repeat(starts, counts)) * every  # [N] frame number in its track
    t = t0[row] + k / group.fps[row]  # [N] s since the flight started
    # Segment of every frame: how many inner breakpoints it has passed.
    segment = np.zeros(total, dtype=np.intp)
    for s in range(1, segments):
        segment += breakpoints[:, s][row] <= t
    flat_segment = row * segments + segment  # [N] row of the stacked segment polynomials
    duration = times.ravel()[flat_segment]
    tau = (t - breakpoints[:, :segments].ravel()[flat_segment]) / duration
    points = evaluate_gathered(batch.position_coefficients.reshape(-1, 8, 3), flat_segment,
                               tau, duration)  # [N, 3] m world
    if config.camera.motion.mode == 'static':
        rotations = group.rotation[row]  # [N, 3, 3]
    else:
        rotations = np.empty((total, 3, 3))
        for j, g in enumerate(live.tolist()):
            span = slice(starts[j], starts[j] + counts[j])
            scene = scene_of(config, group, g, draws[group.members[g]])
            rotations[span] = scene.camera_rotations(t[span] - t0[g], points[span])
    return Tracks(live, counts, starts, t, flat_segment, tau, duration, points, rotations,
                  group.position[row])


def planned_yaw(batch: Any, tracks: Tracks, frames: np.ndarray) -> np.ndarray:
    """``[N]`` rad planned yaw at the frames ``frames`` (others left unset)."""
    yaw = np.empty(len(tracks.t_s))
    yaw[frames] = evaluate_gathered(batch.yaw_coefficients.reshape(-1, 4, 1),
                                    tracks.flat_segment[frames], tracks.tau[frames],
                                    tracks.duration_s[frames])[:, 0]
    return yaw


def fly_plans(mode: str, trajectories: Sequence[Any], t_s: Sequence[np.ndarray]
              ) -> list[Flight]:
    """Fly plans with the flight model ``mode`` (``pd``) in one batched simulation."""
    if not trajectories:
        return []
    if mode != 'pd':
        msg = f'no flight model {mode!r}'
        raise ValueError(msg)
    from uav_synth.flight import SimulationConfig, fly_pd_batch

    return fly_pd_batch(trajectories, t_s, config=SimulationConfig(rate_hz=PD_FLIGHT_RATE_HZ))


def with_flights(tracks: Tracks, fly: np.ndarray, flights: Sequence[Flight]) -> Tracks:
    """``tracks`` whose rows ``fly`` now hold the flown positions and yaw (the plan kept in
    ``planned_points_world``); rows not flown keep NaN yaw and are dropped by the caller."""
    points = tracks.points_world.copy()
    yaw = np.full(len(points), np.nan)
    spans = tracks.spans()
    for j, flight in zip(np.flatnonzero(fly).tolist(), flights, strict=True):
        if not isinstance(flight, InfeasibleError):
            points[spans[j]], yaw[spans[j]] = flight
    return replace(tracks, points_world=points, planned_points_world=tracks.points_world,
                   flown_yaw_rad=yaw)


def project_tracks(config: SynthConfig, tracks: Tracks
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(uv_px [N, 2], in_front [N], visible [N])`` of the frames (see camera.project_world)."""
    return project_world(config.camera.resolved_intrinsics, tracks.points_world,
                         tracks.camera_position, tracks.rotations)


def plan_scene(scene: Scene) -> tuple[Any, np.ndarray]:
    """The plan of one sampled scene, ``(FlatTrajectory, segment_times_s [M-1])``: the batch of
    one of :func:`plan_group` (rest or free boundaries as the scene says).

    Raises:
        ConfigError: A repeated waypoint (zero-length segment); SolverError,
            numpy.linalg.LinAlgError: a problem the solver cannot solve.
    """
    from uav_synth.mst.timing import allocate_segment_times

    times = np.asarray(allocate_segment_times(scene.waypoints_world, scene.speed_mps),
                       dtype=np.float64) / scene.segment_speed_factor

    def boundary(velocity: np.ndarray | None) -> tuple[Any, np.ndarray | None]:
        if velocity is None:
            return _boundary_template('free'), None
        if not velocity.any():
            return _boundary_template('rest'), None
        return _boundary_template('sampled'), velocity[None]

    (start, v0), (end, v1) = boundary(scene.start_velocity_world), boundary(
        scene.end_velocity_world)
    batch = plan_flat_trajectories(scene.waypoints_world[None], times[None],
                                   yaw_rad=scene.yaw_rad[None], start=start, end=end,
                                   start_velocity_mps=v0, end_velocity_mps=v1)
    if not batch.solved[0]:
        msg = 'the reduced minimum-snap problem is not positive definite'
        raise SolverError(msg)
    return batch.trajectory(0), times
