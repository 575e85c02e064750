"""The on-disk synthetic trajectory dataset: a deterministic writer and a validating loader.

Format (documented in docs/DATASET_FORMAT.md): a folder with ``manifest.json`` (format name,
version, record count, generator config, generation statistics, SHA-256 of the array file) and
``trajectories.npz`` (the flat arrays of :class:`uav_synth.records.RecordArrays`: ragged
per-frame arrays concatenated over trajectories, with offsets). The npz is written with fixed
zip timestamps and a fixed entry order, so the same records give byte-identical files.
Version 2 stores per-frame world data in float32 and one camera pose per trajectory for a
static camera; the loader reads versions 1 and 2.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, overload

import numpy as np

from uav_common.errors import excerpt
from uav_common.files import atomic_directory, read_text_file
from uav_common.output_checks import OutputKind
from uav_synth.errors import DatasetFormatError
from uav_synth.records import FIELDS, RecordArrays, TrajectoryRecord

__all__ = ['ARRAYS_NAME', 'DATASET_OUTPUT', 'FORMAT_NAME', 'FORMAT_VERSION', 'MANIFEST_NAME',
           'Dataset', 'RecordArrays', 'TrajectoryRecord', 'load_dataset', 'npz_bytes',
           'write_dataset']

FORMAT_NAME = 'uav-synth-dataset'
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
MANIFEST_NAME = 'manifest.json'
ARRAYS_NAME = 'trajectories.npz'
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)

# Version 1 (read only): name -> (dtype kind, trailing shape, offsets it is indexed by).
_ARRAYS_V1: dict[str, tuple[str, tuple[int, ...], str]] = {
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


def npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    """A deterministic, uncompressed ``.npz`` (readable by ``np.load``): fixed timestamps,
    entries in the order given.

    Stored, not deflated: the arrays are mostly random-looking floats; deflate (level 1) made
    the 53 MB of a 10,000-track dataset 48 MB in 2.2 s, against 0.1 s to store them.
    """
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, 'w', compression=zipfile.ZIP_STORED) as zf:
        for name, array in arrays.items():
            info = zipfile.ZipInfo(f'{name}.npy', date_time=_ZIP_DATE)
            info.external_attr = 0o644 << 16
            big = array.nbytes > 0.9 * zipfile.ZIP64_LIMIT
            with zf.open(info, 'w', force_zip64=big) as entry:
                np.lib.format.write_array(entry, np.ascontiguousarray(array),
                                          allow_pickle=False)
    return buffer.getvalue()


def write_dataset(path: str | Path, records: Sequence[TrajectoryRecord],
                  config: Mapping[str, Any], *, metadata: Mapping[str, Any] | None = None,
                  overwrite: bool = False) -> Path:
    """Write ``records`` as a dataset folder at ``path``, atomically.

    Args:
        path: The dataset folder to create.
        records: The trajectories, in dataset order (a :class:`RecordArrays` is written as
            it is; other records are packed, rounding their float32 fields).
        config: The generator config as a plain mapping (stored in the manifest).
        metadata: Generation statistics (seed, candidates, rejection counts); must be JSON
            serialisable and free of wall-clock values to keep the output reproducible.
        overwrite: Replace an existing folder (only once the new one is complete).

    Raises:
        OutputError: If ``path`` exists without ``overwrite``, is not a dataset this tool
            wrote, or cannot be written; DatasetFormatError: if a record's stamps are not
            ``k / fps``.
    """
    path = Path(path)
    packed = RecordArrays.from_records(records)
    data = npz_bytes({name: packed.arrays[name] for name in FIELDS})
    manifest = {
        'format': FORMAT_NAME,
        'version': FORMAT_VERSION,
        'count': len(records),
        'frames': packed.frames,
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
    if (type(manifest.get('version')) is not int
            or manifest['version'] not in READABLE_VERSIONS):
        raise _fail(manifest_path, 'unsupported format version '
                                   f'{excerpt(manifest.get("version"))} (this reader supports '
                                   f'{" and ".join(map(str, READABLE_VERSIONS))})')
    for key, kind in (('count', int), ('arrays', str), ('arrays_sha256', str),
                      ('config', dict)):
        if not isinstance(manifest.get(key), kind) or isinstance(manifest.get(key), bool):
            raise _fail(manifest_path, f'manifest field {key!r} missing or not a '
                                       f'{kind.__name__}')
    return manifest


def _check_offsets(where: Path, arrays: dict[str, np.ndarray], names: Sequence[str],
                   count: int) -> None:
    for name in names:
        off = arrays[name]
        if off.shape != (count + 1,) or off[0] != 0 or np.any(np.diff(off) < 0):
            raise _fail(where, f'{name} must be {count + 1} non-decreasing offsets from 0, '
                               f'got shape {off.shape}')
    if np.any(np.diff(arrays['waypoint_offsets']) < 2):
        raise _fail(where, 'every trajectory needs at least two waypoints')


def _check_arrays(where: Path, arrays: dict[str, np.ndarray],
                  table: Mapping[str, tuple[Any, tuple[int, ...], str]],
                  lengths: Mapping[str, int], *, exact_dtype: bool) -> None:
    """Shape (from ``lengths`` per axis), dtype and finiteness of every array of ``table``."""
    for name, (dtype, trailing, axis) in table.items():
        a = arrays[name]
        shape = (lengths[axis], *trailing)
        if a.shape != shape:
            raise _fail(where, f'array {name!r} has shape {a.shape}, expected {shape}')
        if exact_dtype:
            ok, wanted = a.dtype == np.dtype(dtype), str(np.dtype(dtype))
        else:
            ok, wanted = a.dtype.kind == dtype, f'kind {dtype!r}'
        if not ok:
            raise _fail(where, f'array {name!r} has dtype {a.dtype}, expected {wanted}')
        # Version 1 fills the frames without a plan with NaN.
        nan_allowed = not exact_dtype and name == 'planned_points_world'
        if a.dtype.kind == 'f' and not nan_allowed and not np.all(np.isfinite(a)):
            raise _fail(where, f'array {name!r} holds NaN or infinite values')


def _records_v1(where: Path, arrays: dict[str, np.ndarray], count: int) -> RecordArrays:
    """A version 1 archive (float64, a camera pose and a planned row per frame) as records."""
    missing = sorted(set(_ARRAYS_V1) - set(arrays))
    if missing:
        raise _fail(where, f'missing arrays: {", ".join(missing)}')
    _check_offsets(where, arrays, ('frame_offsets', 'waypoint_offsets'), count)
    fo, wo = arrays['frame_offsets'], arrays['waypoint_offsets']
    lengths = {'record': count, 'offsets': count + 1, 'frame': int(fo[-1]),
               'waypoint': int(wo[-1]), 'segment': int(wo[-1]) - count}
    _check_arrays(where, arrays, _ARRAYS_V1, lengths, exact_dtype=False)
    planned_frames = np.repeat(arrays['has_planned'], np.diff(fo))
    out = {name: arrays[name] for name in FIELDS if name in _ARRAYS_V1}
    out['pose_offsets'] = fo
    out['planned_points_world'] = arrays['planned_points_world'][planned_frames]
    if not np.all(np.isfinite(out['planned_points_world'])):
        raise _fail(where, "array 'planned_points_world' holds NaN or infinite values")
    return RecordArrays(out)


def _records_v2(where: Path, arrays: dict[str, np.ndarray], count: int) -> RecordArrays:
    missing = sorted(set(FIELDS) - set(arrays))
    if missing:
        raise _fail(where, f'missing arrays: {", ".join(missing)}')
    _check_offsets(where, arrays, ('frame_offsets', 'pose_offsets', 'waypoint_offsets'), count)
    frames, poses = np.diff(arrays['frame_offsets']), np.diff(arrays['pose_offsets'])
    if np.any((poses != 1) & (poses != frames)):
        raise _fail(where, 'every trajectory needs one camera pose or one per frame')
    has_planned = arrays['has_planned']
    if has_planned.shape != (count,) or has_planned.dtype != np.bool_:
        raise _fail(where, f"array 'has_planned' has shape {has_planned.shape} and dtype "
                           f'{has_planned.dtype}, expected ({count},) bool')
    wo = arrays['waypoint_offsets']
    lengths = {'record': count, 'offsets': count + 1, 'frame': int(frames.sum()),
               'pose': int(poses.sum()), 'planned': int(frames[has_planned].sum()),
               'waypoint': int(wo[-1]), 'segment': int(wo[-1]) - count}
    _check_arrays(where, arrays, FIELDS, lengths, exact_dtype=True)
    return RecordArrays({name: arrays[name] for name in FIELDS})


def load_dataset(path: str | Path) -> Dataset:
    """Load and validate a dataset folder written by :func:`write_dataset` (format version 1
    or 2).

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
    read = _records_v1 if manifest['version'] == 1 else _records_v2
    packed = read(arrays_path, arrays, manifest['count'])
    records = []
    for i in range(len(packed)):
        try:
            records.append(packed.record(i))
        except ValueError as exc:
            raise _fail(arrays_path, f'trajectory {i}: invalid intrinsics ({exc})') from exc
    return Dataset(records=tuple(records), config=manifest['config'],
                   metadata=manifest.get('metadata', {}), path=folder)
