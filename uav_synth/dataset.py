"""The on-disk synthetic trajectory dataset: records, a deterministic writer, a validating loader.

Format (documented in docs/DATASET_FORMAT.md): a folder with ``manifest.json`` (format name,
version, record count, generator config, generation statistics, SHA-256 of the array file) and
``trajectories.npz`` (ragged per-frame arrays concatenated over trajectories, with offsets).
The npz is written with fixed zip timestamps and a fixed entry order, so the same records give
byte-identical files.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import struct
import zipfile
import zlib
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, overload

import numpy as np

from uav_common.errors import excerpt
from uav_common.files import OutputKind, atomic_directory, read_text_file
from uav_synth.camera import Intrinsics
from uav_synth.errors import DatasetFormatError

FORMAT_NAME = 'uav-synth-dataset'
FORMAT_VERSION = 1
MANIFEST_NAME = 'manifest.json'
ARRAYS_NAME = 'trajectories.npz'
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)

# name -> (dtype kind, trailing shape, offsets it is indexed by)
_ARRAYS: dict[str, tuple[str, tuple[int, ...], str]] = {
    'index': ('i', (), 'record'),
    'seed': ('i', (), 'record'),
    'fps': ('f', (), 'record'),
    'speed_mps': ('f', (), 'record'),
    'time_offset_s': ('f', (), 'record'),
    'intrinsics': ('f', (11,), 'record'),
    'has_planned': ('b', (), 'record'),
    'frame_offsets': ('i', (), 'offsets'),
    'waypoint_offsets': ('i', (), 'offsets'),
    'stamps_s': ('f', (), 'frame'),
    'track_uv': ('f', (2,), 'frame'),
    'points_world': ('f', (3,), 'frame'),
    'yaw_rad': ('f', (), 'frame'),
    'camera_position_world': ('f', (3,), 'frame'),
    'camera_rotation_world_from_camera': ('f', (3, 3), 'frame'),
    'planned_points_world': ('f', (3,), 'frame'),
    'waypoints_world': ('f', (3,), 'waypoint'),
    'segment_times_s': ('f', (), 'segment'),
}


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


@dataclass(frozen=True, eq=False)
class Dataset(Sequence[TrajectoryRecord]):
    """A loaded dataset: the records plus the generator config and generation statistics."""

    records: tuple[TrajectoryRecord, ...]
    config: dict[str, Any]
    metadata: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None

    def __len__(self) -> int:
        return len(self.records)

    @overload
    def __getitem__(self, i: int) -> TrajectoryRecord: ...

    @overload
    def __getitem__(self, i: slice) -> tuple[TrajectoryRecord, ...]: ...

    def __getitem__(self, i: int | slice) -> TrajectoryRecord | tuple[TrajectoryRecord, ...]:
        return self.records[i]

    def __iter__(self) -> Iterator[TrajectoryRecord]:
        return iter(self.records)


def _pack(records: Sequence[TrajectoryRecord]) -> dict[str, np.ndarray]:
    """Concatenate the records into the flat arrays of the format (see ``_ARRAYS``)."""
    frames = np.array([r.frames for r in records], dtype=np.int64)
    wps = np.array([len(r.waypoints_world) for r in records], dtype=np.int64)

    def cat(name: str, trailing: tuple[int, ...]) -> np.ndarray:
        parts = [np.asarray(getattr(r, name), dtype=np.float64) for r in records]
        if not parts:
            return np.zeros((0, *trailing))
        return np.concatenate(parts, axis=0).reshape(-1, *trailing)

    planned = [r.planned_points_world if r.planned_points_world is not None
               else np.full((r.frames, 3), np.nan) for r in records]
    return {
        'index': np.array([r.index for r in records], dtype=np.int64),
        'seed': np.array([r.seed for r in records], dtype=np.int64),
        'fps': np.array([r.fps for r in records], dtype=np.float64),
        'speed_mps': np.array([r.speed_mps for r in records], dtype=np.float64),
        'time_offset_s': np.array([r.time_offset_s for r in records], dtype=np.float64),
        'intrinsics': np.array([r.intrinsics.as_array() for r in records],
                               dtype=np.float64).reshape(-1, 11),
        'has_planned': np.array([r.planned_points_world is not None for r in records],
                                dtype=bool),
        'frame_offsets': np.concatenate([[0], np.cumsum(frames)]).astype(np.int64),
        'waypoint_offsets': np.concatenate([[0], np.cumsum(wps)]).astype(np.int64),
        'stamps_s': cat('stamps_s', ()),
        'track_uv': cat('track_uv', (2,)),
        'points_world': cat('points_world', (3,)),
        'yaw_rad': cat('yaw_rad', ()),
        'camera_position_world': cat('camera_position_world', (3,)),
        'camera_rotation_world_from_camera': cat('camera_rotation_world_from_camera', (3, 3)),
        'planned_points_world': (np.concatenate(planned, axis=0) if planned
                                 else np.zeros((0, 3))),
        'waypoints_world': cat('waypoints_world', (3,)),
        'segment_times_s': cat('segment_times_s', ()),
    }


def npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    """A deterministic ``.npz`` (readable by ``np.load``): fixed timestamps, entries in order.

    The bytes are those :mod:`zipfile` writes (deflate level 1, one entry per array); the
    entries are compressed in parallel threads (zlib releases the GIL), which matters because
    the random-looking float arrays take most of a large dataset's write time.
    """
    raws = []
    for array in arrays.values():
        entry = io.BytesIO()
        np.lib.format.write_array(entry, np.ascontiguousarray(array), allow_pickle=False)
        raws.append(entry.getvalue())
    if sum(len(r) for r in raws) * 1.05 > zipfile.ZIP64_LIMIT:
        return _zipfile_npz(list(arrays), raws)  # zip64 records: left to zipfile itself
    with ThreadPoolExecutor(max_workers=min(len(raws), os.cpu_count() or 1) or 1) as pool:
        deflated = list(pool.map(_deflate, raws))
    return _zip(list(arrays), raws, deflated)


def _deflate(raw: bytes) -> tuple[bytes, int]:
    """``(deflate stream, crc32)`` of one entry, as zipfile makes them at level 1."""
    compressor = zlib.compressobj(1, zlib.DEFLATED, -15)
    return compressor.compress(raw) + compressor.flush(), zlib.crc32(raw)


def _zip(names: list[str], raws: list[bytes], deflated: list[tuple[bytes, int]]) -> bytes:
    """The archive zipfile writes to a seekable file for these entries (no zip64 fields;
    test_dataset checks the bytes against zipfile's)."""
    dostime = _ZIP_DATE[3] << 11 | _ZIP_DATE[4] << 5 | _ZIP_DATE[5] // 2
    dosdate = (_ZIP_DATE[0] - 1980) << 9 | _ZIP_DATE[1] << 5 | _ZIP_DATE[2]
    out = bytearray()
    central = bytearray()
    for name, raw, (data, crc) in zip(names, raws, deflated, strict=True):
        filename = f'{name}.npy'.encode('ascii')
        offset = len(out)
        out += struct.pack('<4s2B4HL2L2H', b'PK\x03\x04', 20, 0, 0, zipfile.ZIP_DEFLATED,
                           dostime, dosdate, crc, len(data), len(raw), len(filename), 0)
        out += filename
        out += data
        central += struct.pack('<4s4B4HL2L5H2L', b'PK\x01\x02', 20, 3, 20, 0, 0,
                               zipfile.ZIP_DEFLATED, dostime, dosdate, crc, len(data), len(raw),
                               len(filename), 0, 0, 0, 0, 0o644 << 16, offset)
        central += filename
    start = len(out)
    out += central
    out += struct.pack('<4s4H2LH', b'PK\x05\x06', 0, 0, len(names), len(names), len(central),
                       start, 0)
    return bytes(out)


def _zipfile_npz(names: list[str], raws: list[bytes]) -> bytes:
    """:func:`npz_bytes` through zipfile (the reference for :func:`_zip`, and zip64)."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, 'w', compression=zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        for name, raw in zip(names, raws, strict=True):
            info = zipfile.ZipInfo(f'{name}.npy', date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, raw, compresslevel=1)
    return buffer.getvalue()


def write_dataset(path: str | Path, records: Sequence[TrajectoryRecord],
                  config: Mapping[str, Any], *, metadata: Mapping[str, Any] | None = None,
                  overwrite: bool = False) -> Path:
    """Write ``records`` as a dataset folder at ``path``, atomically.

    Args:
        path: The dataset folder to create.
        records: The trajectories, in dataset order.
        config: The generator config as a plain mapping (stored in the manifest).
        metadata: Generation statistics (seed, candidates, rejection counts); must be JSON
            serialisable and free of wall-clock values to keep the output reproducible.
        overwrite: Replace an existing folder (only once the new one is complete).

    Raises:
        OutputError: If ``path`` exists without ``overwrite``, is not a dataset this tool
            wrote, or cannot be written.
    """
    path = Path(path)
    data = npz_bytes(_pack(records))
    manifest = {
        'format': FORMAT_NAME,
        'version': FORMAT_VERSION,
        'count': len(records),
        'frames': int(sum(r.frames for r in records)),
        'arrays': ARRAYS_NAME,
        'arrays_sha256': hashlib.sha256(data).hexdigest(),
        'config': dict(config),
        'metadata': dict(metadata or {}),
    }
    text = json.dumps(manifest, indent=2, sort_keys=True, allow_nan=False) + '\n'
    with atomic_directory(path, DATASET_OUTPUT, overwrite=overwrite) as tmp:
        (tmp / ARRAYS_NAME).write_bytes(data)
        (tmp / MANIFEST_NAME).write_text(text, encoding='utf-8')
    return path


def _is_manifest(path: Path) -> bool:
    try:
        manifest = json.loads(path.read_text(encoding='utf-8'))
    except (OSError, ValueError, RecursionError):  # unreadable, not UTF-8 / JSON, too deep
        return False
    return isinstance(manifest, dict) and manifest.get('format') == FORMAT_NAME


#: A dataset folder, as :func:`write_dataset` writes it (what ``--overwrite`` may replace).
DATASET_OUTPUT = OutputKind('dataset', MANIFEST_NAME, (MANIFEST_NAME, ARRAYS_NAME),
                            _is_manifest)


def _fail(where: Path, what: str) -> DatasetFormatError:
    return DatasetFormatError(f'{where}: {what}')


def _read_manifest(folder: Path) -> dict[str, Any]:
    manifest_path = folder / MANIFEST_NAME
    if not folder.is_dir():
        raise _fail(folder, 'not a dataset folder (missing or not a directory)')
    text = read_text_file(manifest_path, what='dataset manifest', error=DatasetFormatError)
    try:
        manifest = json.loads(text)
    except json.JSONDecodeError as exc:
        raise _fail(manifest_path, f'manifest is not valid JSON ({exc})') from exc
    except RecursionError as exc:
        raise _fail(manifest_path, 'manifest JSON is nested too deeply to parse') from exc
    if not isinstance(manifest, dict) or manifest.get('format') != FORMAT_NAME:
        found = manifest.get('format') if isinstance(manifest, dict) else type(manifest).__name__
        raise _fail(manifest_path, f'not a {FORMAT_NAME} manifest (format={excerpt(found)})')
    if type(manifest.get('version')) is not int or manifest['version'] != FORMAT_VERSION:
        raise _fail(manifest_path, 'unsupported format version '
                                   f'{excerpt(manifest.get("version"))} '
                                   f'(this reader supports {FORMAT_VERSION})')
    for key, kind in (('count', int), ('arrays', str), ('arrays_sha256', str),
                      ('config', dict)):
        if not isinstance(manifest.get(key), kind) or isinstance(manifest.get(key), bool):
            raise _fail(manifest_path, f'manifest field {key!r} missing or not a '
                                       f'{kind.__name__}')
    return manifest


def _validate(where: Path, arrays: dict[str, np.ndarray], count: int) -> None:
    missing = sorted(set(_ARRAYS) - set(arrays))
    if missing:
        raise _fail(where, f'missing arrays: {", ".join(missing)}')
    fo, wo = arrays['frame_offsets'], arrays['waypoint_offsets']
    for name, off in (('frame_offsets', fo), ('waypoint_offsets', wo)):
        if off.shape != (count + 1,) or off[0] != 0 or np.any(np.diff(off) < 0):
            raise _fail(where, f'{name} must be {count + 1} non-decreasing offsets from 0, '
                               f'got shape {off.shape}')
    if np.any(np.diff(wo) < 2):
        raise _fail(where, 'every trajectory needs at least two waypoints')
    lengths = {'record': count, 'offsets': count + 1, 'frame': int(fo[-1]),
               'waypoint': int(wo[-1]), 'segment': int(wo[-1]) - count}
    for name, (kind, trailing, axis) in _ARRAYS.items():
        a = arrays[name]
        shape = (lengths[axis], *trailing)
        if a.shape != shape:
            raise _fail(where, f'array {name!r} has shape {a.shape}, expected {shape}')
        if a.dtype.kind != kind:
            raise _fail(where, f'array {name!r} has dtype {a.dtype}, expected kind {kind!r}')
        if kind == 'f' and name != 'planned_points_world' and not np.all(np.isfinite(a)):
            raise _fail(where, f'array {name!r} holds NaN or infinite values')


def load_dataset(path: str | Path) -> Dataset:
    """Load and validate a dataset folder written by :func:`write_dataset`.

    Raises:
        DatasetFormatError: Naming the file and what is wrong, for a missing, truncated,
            corrupt or foreign dataset.
    """
    folder = Path(path)
    manifest = _read_manifest(folder)
    arrays_path = folder / manifest['arrays']
    try:
        data = arrays_path.read_bytes()
    except OSError as exc:
        raise _fail(arrays_path, f'cannot read arrays: {exc.strerror or exc}') from exc
    digest = hashlib.sha256(data).hexdigest()
    if digest != manifest['arrays_sha256']:
        raise _fail(arrays_path, f'checksum mismatch (file truncated or modified): sha256 '
                                 f'{digest[:12]}..., manifest says '
                                 f'{manifest["arrays_sha256"][:12]}...')
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in npz.files}
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
        raise _fail(arrays_path, f'not a readable npz archive ({exc})') from exc
    count = manifest['count']
    _validate(arrays_path, arrays, count)

    fo, wo = arrays['frame_offsets'], arrays['waypoint_offsets']
    records = []
    for i in range(count):
        f0, f1 = int(fo[i]), int(fo[i + 1])
        w0, w1 = int(wo[i]), int(wo[i + 1])
        s0, s1 = w0 - i, w1 - i - 1  # each trajectory has one segment fewer than waypoints
        try:
            intr = Intrinsics.from_array(arrays['intrinsics'][i])
        except ValueError as exc:
            raise _fail(arrays_path, f'trajectory {i}: invalid intrinsics ({exc})') from exc
        records.append(TrajectoryRecord(
            index=int(arrays['index'][i]), seed=int(arrays['seed'][i]),
            fps=float(arrays['fps'][i]), stamps_s=arrays['stamps_s'][f0:f1],
            track_uv=arrays['track_uv'][f0:f1], intrinsics=intr,
            camera_position_world=arrays['camera_position_world'][f0:f1],
            camera_rotation_world_from_camera=arrays['camera_rotation_world_from_camera'][f0:f1],
            points_world=arrays['points_world'][f0:f1], yaw_rad=arrays['yaw_rad'][f0:f1],
            waypoints_world=arrays['waypoints_world'][w0:w1],
            segment_times_s=arrays['segment_times_s'][s0:s1],
            speed_mps=float(arrays['speed_mps'][i]),
            time_offset_s=float(arrays['time_offset_s'][i]),
            planned_points_world=(arrays['planned_points_world'][f0:f1]
                                  if arrays['has_planned'][i] else None)))
    return Dataset(records=tuple(records), config=manifest['config'],
                   metadata=manifest.get('metadata', {}), path=folder)
