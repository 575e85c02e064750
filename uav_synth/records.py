"""Synthetic trajectories in memory: one :class:`TrajectoryRecord` each, or many as the flat
arrays of the dataset format (:class:`RecordArrays`).

The generator builds :class:`RecordArrays` (its workers send them to the parent, the writer
stores them as they are) and hands out records as views of them, so a trajectory in memory
holds exactly what its dataset file holds: per-frame world data in float32, the image track in
float64, and one camera pose per trajectory when the camera does not move.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import overload

import numpy as np

from uav_common.sensors import Intrinsics
from uav_synth.errors import DatasetFormatError


@dataclass(frozen=True, eq=False)
class TrajectoryRecord:
    """One accepted synthetic trajectory, every frame visible.

    Attributes:
        index: Candidate index; with ``seed`` it reproduces the record
            (``SeedSequence([seed, index])``).
        seed: The dataset seed.
        fps: Camera frame rate, frames per second.
        stamps_s: ``[T]`` seconds since the first frame (``k / fps``).
        track_uv: ``[T, 2]`` px, image position of the centre of mass.
        intrinsics: Camera intrinsics.
        camera_position_world: ``[T, 3]`` m, optical centre per frame.
        camera_rotation_world_from_camera: ``[T, 3, 3]`` per frame.
        points_world: ``[T, 3]`` m, centre of mass (flown, or planned when not simulated).
        yaw_rad: ``[T]`` vehicle yaw.
        waypoints_world: ``[M, 3]`` m, all waypoints of the planned flight.
        segment_times_s: ``[M-1]`` s, durations of the planned segments.
        speed_mps: Nominal speed of the time allocation, m/s.
        time_offset_s: Flight time of the first frame (non-zero when a flight was cut).
        planned_points_world: ``[T, 3]`` m planned positions when a flight was simulated.
    """

    index: int
    seed: int
    fps: float
    stamps_s: np.ndarray
    track_uv: np.ndarray
    intrinsics: Intrinsics
    camera_position_world: np.ndarray
    camera_rotation_world_from_camera: np.ndarray
    points_world: np.ndarray
    yaw_rad: np.ndarray
    waypoints_world: np.ndarray
    segment_times_s: np.ndarray
    speed_mps: float = 0.0
    time_offset_s: float = 0.0
    planned_points_world: np.ndarray | None = field(default=None)

    def __post_init__(self) -> None:
        T = len(self.stamps_s)
        expected = {'track_uv': (T, 2), 'camera_position_world': (T, 3),
                    'camera_rotation_world_from_camera': (T, 3, 3), 'points_world': (T, 3),
                    'yaw_rad': (T,)}
        if self.planned_points_world is not None:
            expected['planned_points_world'] = (T, 3)
        M = len(self.waypoints_world)
        expected['waypoints_world'] = (M, 3)
        expected['segment_times_s'] = (max(M - 1, 0),)
        for name, shape in expected.items():
            actual = np.shape(getattr(self, name))
            if actual != shape:
                msg = f'trajectory {self.index}: {name} has shape {actual}, expected {shape}'
                raise DatasetFormatError(msg)

    @property
    def frames(self) -> int:
        return len(self.stamps_s)

    @property
    def tracking_error_m(self) -> np.ndarray | None:
        """``[T]`` m distance between flown and planned positions, or None if not simulated."""
        if self.planned_points_world is None:
            return None
        return np.linalg.norm(self.points_world - self.planned_points_world, axis=1)


# The arrays of the dataset format (version 2, docs/DATASET_FORMAT.md):
# name -> (dtype in memory and on disk, trailing shape, axis it runs along). Axes: one row per
# record, ``offsets`` (records + 1), per frame, per camera pose (one per record for a static
# camera, else one per frame), per frame of the records with a plan, per waypoint, per segment.
FIELDS: dict[str, tuple[type, tuple[int, ...], str]] = {
    'index': (np.int64, (), 'record'),
    'seed': (np.int64, (), 'record'),
    'fps': (np.float64, (), 'record'),
    'speed_mps': (np.float64, (), 'record'),
    'time_offset_s': (np.float64, (), 'record'),
    'intrinsics': (np.float64, (11,), 'record'),
    'has_planned': (np.bool_, (), 'record'),
    'frame_offsets': (np.int64, (), 'offsets'),
    'pose_offsets': (np.int64, (), 'offsets'),
    'waypoint_offsets': (np.int64, (), 'offsets'),
    'track_uv': (np.float64, (2,), 'frame'),
    'points_world': (np.float32, (3,), 'frame'),
    'yaw_rad': (np.float32, (), 'frame'),
    'camera_position_world': (np.float32, (3,), 'pose'),
    'camera_rotation_world_from_camera': (np.float32, (3, 3), 'pose'),
    'planned_points_world': (np.float32, (3,), 'planned'),
    'waypoints_world': (np.float64, (3,), 'waypoint'),
    'segment_times_s': (np.float64, (), 'segment'),
}
_RAGGED = ('frame', 'pose', 'planned', 'waypoint', 'segment')


def offsets_of(counts: Sequence[int] | np.ndarray) -> np.ndarray:
    """``[n + 1]`` int64 offsets of ``n`` consecutive runs of ``counts`` entries."""
    return np.concatenate([[0], np.cumsum(counts, dtype=np.int64)]).astype(np.int64)


def ranges(first: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """The ranges ``first[i] .. first[i] + lengths[i] - 1``, concatenated."""
    ends = np.cumsum(lengths)
    return np.arange(int(ends[-1]) if len(ends) else 0) + np.repeat(first - (ends - lengths),
                                                                      lengths)


def ragged_rows(offsets: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Indices of the entries of ``rows`` in a ragged array with ``offsets``, concatenated."""
    rows = np.asarray(rows, dtype=np.intp)
    return ranges(offsets[rows], offsets[rows + 1] - offsets[rows])


def _is_constant(values: np.ndarray) -> bool:
    """Whether every row of ``values`` equals its first (a broadcast view is, for free)."""
    return values.strides[0] == 0 or bool((values == values[:1]).all())


@dataclass(frozen=True, eq=False)
class RecordArrays(Sequence[TrajectoryRecord]):
    """Trajectories as the flat arrays of the dataset format (:data:`FIELDS`), in order.

    Indexing gives :class:`TrajectoryRecord` views: float32 fields as float64 copies, the
    stamps as ``k / fps``, a static camera's pose broadcast (read only) over the frames.
    """

    arrays: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.arrays['index'])

    @property
    def frames(self) -> int:
        return int(self.arrays['frame_offsets'][-1])

    def offsets(self, axis: str) -> np.ndarray:
        """``[N + 1]`` start of each record's entries along ``axis`` (see :data:`FIELDS`)."""
        a = self.arrays
        if axis in ('frame', 'pose', 'waypoint'):
            return a[f'{axis}_offsets']
        if axis == 'segment':
            return a['waypoint_offsets'] - np.arange(len(self) + 1)
        return offsets_of(np.diff(a['frame_offsets']) * a['has_planned'])

    @functools.cached_property
    def _planned_offsets(self) -> np.ndarray:
        return self.offsets('planned')

    @overload
    def __getitem__(self, i: int) -> TrajectoryRecord: ...

    @overload
    def __getitem__(self, i: slice) -> tuple[TrajectoryRecord, ...]: ...

    def __getitem__(self, i: int | slice) -> TrajectoryRecord | tuple[TrajectoryRecord, ...]:
        if isinstance(i, slice):
            return tuple(self.record(j) for j in range(len(self))[i])
        n = len(self)
        if not -n <= i < n:
            msg = f'record {i} of {n}'
            raise IndexError(msg)
        return self.record(i % n)

    def __iter__(self) -> Iterator[TrajectoryRecord]:
        return (self.record(i) for i in range(len(self)))

    def record(self, i: int) -> TrajectoryRecord:
        """Record ``i`` (``0 <= i < len``) as a :class:`TrajectoryRecord`.

        Raises:
            ValueError: If its intrinsics are invalid.
        """
        a = self.arrays
        f0, f1 = int(a['frame_offsets'][i]), int(a['frame_offsets'][i + 1])
        p0, p1 = int(a['pose_offsets'][i]), int(a['pose_offsets'][i + 1])
        w0, w1 = int(a['waypoint_offsets'][i]), int(a['waypoint_offsets'][i + 1])
        n, fps = f1 - f0, float(a['fps'][i])
        position = a['camera_position_world'][p0:p1].astype(np.float64)
        rotation = a['camera_rotation_world_from_camera'][p0:p1].astype(np.float64)
        if p1 - p0 != n:  # one pose for all the frames
            position = np.broadcast_to(position, (n, 3))
            rotation = np.broadcast_to(rotation, (n, 3, 3))
        planned = None
        if a['has_planned'][i]:
            start = int(self._planned_offsets[i])
            planned = a['planned_points_world'][start:start + n].astype(np.float64)
        return TrajectoryRecord(
            index=int(a['index'][i]), seed=int(a['seed'][i]), fps=fps,
            stamps_s=np.arange(n) / fps, track_uv=a['track_uv'][f0:f1],
            intrinsics=Intrinsics.from_array(a['intrinsics'][i]),
            camera_position_world=position, camera_rotation_world_from_camera=rotation,
            points_world=a['points_world'][f0:f1].astype(np.float64),
            yaw_rad=a['yaw_rad'][f0:f1].astype(np.float64),
            waypoints_world=a['waypoints_world'][w0:w1],
            segment_times_s=a['segment_times_s'][w0 - i:w1 - i - 1],
            speed_mps=float(a['speed_mps'][i]), time_offset_s=float(a['time_offset_s'][i]),
            planned_points_world=planned)

    @classmethod
    def empty(cls) -> RecordArrays:
        return cls({name: np.zeros((1 if axis == 'offsets' else 0, *trailing), dtype=dtype)
                    for name, (dtype, trailing, axis) in FIELDS.items()})

    @classmethod
    def from_records(cls, records: Sequence[TrajectoryRecord]) -> RecordArrays:
        """The arrays of ``records`` (float32 fields rounded; one pose for a static camera).

        Raises:
            DatasetFormatError: If a record's stamps are not ``k / fps``.
        """
        if isinstance(records, RecordArrays):
            return records
        if not records:
            return cls.empty()
        static = []
        for r in records:
            if not np.allclose(r.stamps_s, np.arange(r.frames) / r.fps, rtol=0.0, atol=1e-9):
                msg = (f'trajectory {r.index}: stamps_s must be k / fps (the format stores '
                       'the frame rate, not the stamps)')
                raise DatasetFormatError(msg)
            static.append(r.frames > 1 and _is_constant(r.camera_position_world)
                          and _is_constant(r.camera_rotation_world_from_camera))

        def cat(name: str, parts: list[np.ndarray]) -> np.ndarray:
            dtype, trailing, _ = FIELDS[name]
            if not parts:
                return np.zeros((0, *trailing), dtype=dtype)
            return np.concatenate(parts).astype(dtype, copy=False).reshape(-1, *trailing)

        def pose(name: str) -> np.ndarray:
            return cat(name, [getattr(r, name)[:1] if s else getattr(r, name)
                              for r, s in zip(records, static, strict=True)])

        planned = [r.planned_points_world for r in records if r.planned_points_world is not None]
        return cls({
            'index': np.array([r.index for r in records], dtype=np.int64),
            'seed': np.array([r.seed for r in records], dtype=np.int64),
            'fps': np.array([r.fps for r in records], dtype=np.float64),
            'speed_mps': np.array([r.speed_mps for r in records], dtype=np.float64),
            'time_offset_s': np.array([r.time_offset_s for r in records], dtype=np.float64),
            'intrinsics': np.array([r.intrinsics.as_array() for r in records]),
            'has_planned': np.array([r.planned_points_world is not None for r in records]),
            'frame_offsets': offsets_of([r.frames for r in records]),
            'pose_offsets': offsets_of([1 if s else r.frames
                                        for r, s in zip(records, static, strict=True)]),
            'waypoint_offsets': offsets_of([len(r.waypoints_world) for r in records]),
            'track_uv': cat('track_uv', [r.track_uv for r in records]),
            'points_world': cat('points_world', [r.points_world for r in records]),
            'yaw_rad': cat('yaw_rad', [r.yaw_rad for r in records]),
            'camera_position_world': pose('camera_position_world'),
            'camera_rotation_world_from_camera': pose('camera_rotation_world_from_camera'),
            'planned_points_world': cat('planned_points_world', planned),
            'waypoints_world': cat('waypoints_world', [r.waypoints_world for r in records]),
            'segment_times_s': cat('segment_times_s', [r.segment_times_s for r in records]),
        })

    @classmethod
    def concatenate(cls, parts: Sequence[RecordArrays]) -> RecordArrays:
        """The records of ``parts``, one after another."""
        parts = [p for p in parts if len(p)]
        if len(parts) <= 1:
            return parts[0] if parts else cls.empty()
        out = {}
        for name, (_, _, axis) in FIELDS.items():
            if axis == 'offsets':
                shifts = np.cumsum([0] + [int(p.arrays[name][-1]) for p in parts[:-1]])
                out[name] = np.concatenate(
                    [parts[0].arrays[name][:1]]
                    + [p.arrays[name][1:] + s for p, s in zip(parts, shifts, strict=True)])
            else:
                out[name] = np.concatenate([p.arrays[name] for p in parts])
        return cls(out)

    def take(self, rows: Sequence[int] | np.ndarray) -> RecordArrays:
        """The records ``rows``, in that order."""
        rows = np.asarray(rows, dtype=np.intp)
        out = {}
        for axis in ('record', *_RAGGED):
            names = [n for n, (_, _, a) in FIELDS.items() if a == axis]
            index = rows if axis == 'record' else ragged_rows(self.offsets(axis), rows)
            for name in names:
                out[name] = self.arrays[name][index]
        for axis in ('frame', 'pose', 'waypoint'):
            out[f'{axis}_offsets'] = offsets_of(np.diff(self.arrays[f'{axis}_offsets'])[rows])
        return RecordArrays(out)
