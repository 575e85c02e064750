"""Sampling stage: the draws of each candidate and the scene geometry of a group of them.

Candidate ``i`` of a run with seed ``s`` draws everything from ``SeedSequence([s, i])``
(:func:`uav_synth.scene.draw_scene`); the geometry (camera pose, waypoints in the world,
yaw, segment times, boundary velocities) is then computed for a whole group of candidates
with the same waypoint count in stacked numpy calls. Every operation is per candidate
(element-wise arithmetic, written-out small products), so a candidate's geometry does not
depend on which others share its group.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from numpy.random.bit_generator import ISeedSequence

from uav_synth.camera import frustum_points_from_draws, rotation_from_heading_inclination
from uav_synth.camera_motion import camera_motion_from_draws
from uav_synth.pipeline.config import SynthConfig
from uav_synth.scene import Scene, SceneDraws, draw_scene


@dataclass
class Group:
    """Candidates with the same waypoint count M: arrays over the group (G members).

    ``start_velocity`` / ``end_velocity`` are set for ``sampled`` boundaries only; a zero row
    there means a rest condition (see :func:`uav_synth.pipeline.stages.plan_group`).
    """

    members: list[int]  # [G] positions in the batch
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
    start_velocity: np.ndarray | None  # [G, 3] m/s world ('sampled' only)
    end_velocity: np.ndarray | None

    def select(self, keep: np.ndarray) -> Group:
        """The group restricted to the members where ``keep [G]`` is True."""
        values = {name: (value[keep] if isinstance(value, np.ndarray) else value)
                  for name, value in vars(self).items()}
        values['members'] = [m for m, k in zip(self.members, keep.tolist(), strict=True) if k]
        return Group(**values)


# numpy's SeedSequence constants (numpy/random/bit_generator.pyx, O'Neill's seed_seq_fe).
_MASK32 = 0xFFFFFFFF
_INIT_A, _MULT_A, _INIT_B, _MULT_B = 0x43B0D7E5, 0x931E8875, 0x8B51F9DD, 0x58F38DED
_MIX_L, _MIX_R, _POOL_SIZE = 0xCA01F9DD, 0x4973F715, 4


class _Hash:
    """SeedSequence's hashmix with its running constant, on ``[B]`` uint32 words."""

    def __init__(self, const: int) -> None:
        self.const = const

    def __call__(self, value: np.ndarray) -> np.ndarray:
        value = value ^ np.uint32(self.const)
        self.const = (self.const * _MULT_A) & _MASK32
        value = value * np.uint32(self.const)
        return value ^ (value >> np.uint32(16))


def _mix(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    r: np.ndarray = np.uint32(_MIX_L) * x - np.uint32(_MIX_R) * y
    return r ^ (r >> np.uint32(16))


def _words(n: int) -> list[int]:
    """The uint32 words of a non-negative int, least significant first (as SeedSequence)."""
    out = [n & _MASK32]
    n >>= 32
    while n:
        out.append(n & _MASK32)
        n >>= 32
    return out


def seed_states(seed: int, indices: Sequence[int]) -> np.ndarray:
    """``[B, 4]`` uint64: ``SeedSequence([seed, i]).generate_state(4, uint64)`` for every
    ``i`` of ``indices`` (each below 2**32), computed for all of them at once.

    SeedSequence hashes its entropy in a Python-level loop per instance, a fifth of a
    candidate's time; the same uint32 arithmetic over arrays gives the same words.
    """
    idx = np.asarray(indices, dtype=np.uint64)
    count = len(idx)
    entropy = [np.full(count, w, dtype=np.uint32) for w in _words(int(seed))]
    entropy.append(idx.astype(np.uint32))
    h = _Hash(_INIT_A)
    zero = np.zeros(count, dtype=np.uint32)
    mixer = [h(entropy[i] if i < len(entropy) else zero) for i in range(_POOL_SIZE)]
    for src in range(_POOL_SIZE):
        for dst in range(_POOL_SIZE):
            if src != dst:
                mixer[dst] = _mix(mixer[dst], h(mixer[src]))
    for src in range(_POOL_SIZE, len(entropy)):
        for dst in range(_POOL_SIZE):
            mixer[dst] = _mix(mixer[dst], h(entropy[src]))
    const = _INIT_B
    state = np.empty((count, 8), dtype='<u4')
    for i in range(8):
        v = mixer[i % _POOL_SIZE] ^ np.uint32(const)
        const = (const * _MULT_B) & _MASK32
        v = v * np.uint32(const)
        state[:, i] = v ^ (v >> np.uint32(16))
    return state.view('<u8').astype(np.uint64)


class _FixedState(ISeedSequence):
    """A seed sequence whose state is already known (see seed_states)."""

    __slots__ = ('state',)

    def __init__(self, state: np.ndarray) -> None:
        self.state = state

    def generate_state(self, n_words: int, dtype: Any = np.uint32) -> np.ndarray:
        if n_words != len(self.state) or np.dtype(dtype) != np.uint64:
            msg = f'this state holds {len(self.state)} uint64 words'
            raise ValueError(msg)
        return self.state


def candidate_streams(seed: int, indices: Sequence[int]) -> list[np.random.Generator]:
    """The generator of each candidate: ``default_rng(SeedSequence([seed, i]))``, same stream."""
    if not len(indices) or min(indices) < 0 or max(indices) > _MASK32:
        return [np.random.default_rng(np.random.SeedSequence([seed, i])) for i in indices]
    # A BitGenerator takes any ISeedSequence (numpy's stubs name only SeedSequence).
    return [np.random.Generator(np.random.PCG64(_FixedState(row)))  # type: ignore[arg-type]
            for row in seed_states(seed, indices)]


def draw_candidates(config: SynthConfig, seed: int, indices: Sequence[int]
                    ) -> list[SceneDraws]:
    """The draws of candidates ``indices`` of the run with ``seed``, each from its own stream."""
    cam, traj = config.camera, config.trajectory
    return [draw_scene(rng, cam, traj) for rng in candidate_streams(seed, indices)]


def groups_by_waypoint_count(draws: Sequence[SceneDraws]) -> list[list[int]]:
    """Positions in ``draws`` grouped by waypoint count, in order of first appearance."""
    by_count: dict[int, list[int]] = {}
    for position, d in enumerate(draws):
        by_count.setdefault(d.waypoint_count, []).append(position)
    return list(by_count.values())


def _lerp(u: np.ndarray, bounds: tuple[float, float]) -> np.ndarray:
    return bounds[0] + u * (bounds[1] - bounds[0])


def _unit_rows(v: np.ndarray) -> np.ndarray:
    """Rows of ``v [B, 3]`` scaled to unit length (zero rows stay zero)."""
    n = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2])
    return v / np.where(n > 0, n, 1.0)[:, None]


def _waypoints_cam(config: SynthConfig, d: list[SceneDraws]) -> np.ndarray:
    """``[G, M, 3]`` m optical-frame waypoints of the group's draws."""
    cam = config.camera
    # The trajectory mode decides which of the two draws every scene has.
    if config.trajectory.continuous:
        return np.stack(cast(list[np.ndarray], [x.walk_points_cam for x in d]))
    frustum_draws = cast(list[np.ndarray], [x.frustum_draws for x in d])
    return frustum_points_from_draws(cam.resolved_intrinsics, np.stack(frustum_draws),
                                     cam.near_m, cam.far_m, margin_px=cam.waypoint_margin_px)


def _boundary_velocity(mode: str, which: str, d: list[SceneDraws], segment: np.ndarray
                       ) -> np.ndarray | None:
    """``[G, 3]`` m/s sampled boundary velocities next to ``segment [G, 3]``, or None."""
    if mode != 'sampled':
        return None
    spd = np.array([getattr(x, which)[0] for x in d])
    noise = np.stack([getattr(x, which)[1] for x in d])
    return spd[:, None] * _unit_rows(_unit_rows(segment) + noise)


def group_geometry(config: SynthConfig, draws: Sequence[SceneDraws], members: list[int]
                   ) -> Group:
    """The scene geometry of the group ``members`` of ``draws``, vectorised."""
    cam, traj = config.camera, config.trajectory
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
    points_cam = _waypoints_cam(config, d)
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
    times = distance / speed[:, None] / factor  # 0 for a repeated waypoint (rejected later)
    start = _boundary_velocity(traj.start_velocity, 'start_draw', d, delta[:, 0])
    end = _boundary_velocity(traj.end_velocity, 'end_draw', d, delta[:, -1])
    return Group(list(members), height, heading, inclination, speed, fps, R, position,
                 waypoints, yaw, times, start, end)


def scene_of(config: SynthConfig, group: Group, g: int, draws: SceneDraws) -> Scene:
    """Member ``g`` of a group as a :class:`~uav_synth.scene.Scene` (its boundary velocities as
    the scene states them: zero at rest, None when free, the sampled one otherwise)."""
    def boundary(mode: str, sampled: np.ndarray | None) -> np.ndarray | None:
        if mode == 'rest':
            return np.zeros(3)
        return None if sampled is None else sampled[g].copy()

    trajectory = config.trajectory
    return Scene(intrinsics=config.camera.resolved_intrinsics,
                 camera_position_world=group.position[g], heading_rad=float(group.heading[g]),
                 inclination_rad=float(group.inclination[g]), near_m=config.camera.near_m,
                 far_m=config.camera.far_m, waypoints_world=group.waypoints[g],
                 yaw_rad=group.yaw[g], speed_mps=float(group.speed[g]),
                 segment_speed_factor=draws.segment_speed_factor, fps=float(group.fps[g]),
                 start_velocity_world=boundary(trajectory.start_velocity, group.start_velocity),
                 end_velocity_world=boundary(trajectory.end_velocity, group.end_velocity),
                 cut_first_last=trajectory.continuous,
                 motion=camera_motion_from_draws(config.camera.motion, draws.motion_uniforms))


def sample_scene(rng: np.random.Generator, config: SynthConfig) -> Scene:
    """One scene drawn from ``config``'s distributions (every draw from ``rng``): the batch of
    one of :func:`draw_scene` and :func:`group_geometry`."""
    draws = draw_scene(rng, config.camera, config.trajectory)
    return scene_of(config, group_geometry(config, [draws], [0]), 0, draws)
