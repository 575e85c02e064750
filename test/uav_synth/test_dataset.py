"""Tests of the dataset format: round trip, determinism, atomicity, clear errors on bad files."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from uav_common.output_checks import OutputError
from uav_common.sensors import Intrinsics
from uav_synth.camera import PAPER_INTRINSICS
from uav_synth.dataset import (
    ARRAYS_NAME,
    MANIFEST_NAME,
    TrajectoryRecord,
    load_dataset,
    write_dataset,
)
from uav_synth.errors import DatasetFormatError


def make_record(index: int, frames: int, waypoints: int, *, intrinsics: Intrinsics =
                PAPER_INTRINSICS, planned: bool = False, seed: int = 5) -> TrajectoryRecord:
    rng = np.random.default_rng(index)
    fps = 10.0 + index
    return TrajectoryRecord(
        index=index, seed=seed, fps=fps, stamps_s=np.arange(frames) / fps,
        track_uv=rng.uniform(0, 600, (frames, 2)), intrinsics=intrinsics,
        camera_position_world=np.tile([0.0, 0.0, 1.5], (frames, 1)),
        camera_rotation_world_from_camera=np.tile(np.eye(3), (frames, 1, 1)),
        points_world=rng.normal(size=(frames, 3)), yaw_rad=rng.normal(size=frames),
        waypoints_world=rng.normal(size=(waypoints, 3)),
        segment_times_s=rng.uniform(1, 2, waypoints - 1), speed_mps=3.0,
        time_offset_s=0.25 * index,
        planned_points_world=rng.normal(size=(frames, 3)) if planned else None)


def _records():
    return [make_record(0, 25, 3), make_record(3, 40, 7, planned=True),
            make_record(4, 21, 2, intrinsics=Intrinsics(
                640, 512, 800.0, 800.0, 320.0, 256.0, (0.1, 0.0, 0.0, 0.0, 0.0)))]


FLOAT32_FIELDS = ('camera_position_world', 'camera_rotation_world_from_camera', 'points_world',
                  'yaw_rad', 'planned_points_world')


def _assert_same(a: TrajectoryRecord, b: TrajectoryRecord, *, stored: bool = True) -> None:
    """``b`` holds what ``a`` holds; with ``stored``, as the format stores it (float32 fields
    rounded to float32, every value float64 in memory)."""
    assert (a.index, a.seed, a.fps, a.speed_mps, a.time_offset_s) == (
        b.index, b.seed, b.fps, b.speed_mps, b.time_offset_s)
    assert a.intrinsics == b.intrinsics
    if a.planned_points_world is None:
        assert b.planned_points_world is None
    for name in ('stamps_s', 'track_uv', 'waypoints_world', 'segment_times_s',
                 *FLOAT32_FIELDS):
        expected = getattr(a, name)
        if expected is None:
            continue
        if stored and name in FLOAT32_FIELDS:
            expected = np.asarray(expected).astype(np.float32).astype(np.float64)
        assert getattr(b, name).dtype == np.float64, name
        np.testing.assert_array_equal(getattr(b, name), expected, err_msg=name)


def test_round_trip_preserves_every_field(tmp_path):
    records = _records()
    out = write_dataset(tmp_path / 'ds', records, {'a': 1}, metadata={'seed': 5})
    ds = load_dataset(out)
    assert len(ds) == 3 and ds.config == {'a': 1} and ds.metadata == {'seed': 5}
    for a, b in zip(records, ds, strict=True):
        _assert_same(a, b)
    assert ds[1].tracking_error_m is not None and ds[0].tracking_error_m is None
    manifest = json.loads((out / MANIFEST_NAME).read_text())
    assert manifest['format'] == 'uav-synth-dataset' and manifest['version'] == 2
    assert manifest['count'] == 3 and manifest['frames'] == 86


def test_empty_dataset_round_trips(tmp_path):
    assert len(load_dataset(write_dataset(tmp_path / 'empty', [], {}))) == 0


def test_writing_is_byte_identical(tmp_path):
    a = write_dataset(tmp_path / 'a', _records(), {'x': [1, 2]}, metadata={'seed': 1})
    b = write_dataset(tmp_path / 'b', _records(), {'x': [1, 2]}, metadata={'seed': 1})
    for name in (MANIFEST_NAME, ARRAYS_NAME):
        assert (a / name).read_bytes() == (b / name).read_bytes()
    with zipfile.ZipFile(a / ARRAYS_NAME) as zf:
        assert {info.date_time for info in zf.infolist()} == {(1980, 1, 1, 0, 0, 0)}


def test_existing_output_is_kept_without_overwrite(tmp_path):
    out = write_dataset(tmp_path / 'ds', _records()[:1], {})
    before = (out / ARRAYS_NAME).read_bytes()
    with pytest.raises(OutputError, match='already exists'):
        write_dataset(out, _records(), {})
    assert (out / ARRAYS_NAME).read_bytes() == before
    write_dataset(out, _records(), {}, overwrite=True)
    assert len(load_dataset(out)) == 3


def test_unwritable_parent_gives_output_error(tmp_path):
    blocker = tmp_path / 'file'
    blocker.write_text('not a folder')
    with pytest.raises(OutputError):
        write_dataset(blocker / 'ds', _records(), {})


def test_record_with_inconsistent_shapes_is_refused():
    with pytest.raises(DatasetFormatError, match='track_uv'):
        TrajectoryRecord(index=0, seed=0, fps=10.0, stamps_s=np.zeros(5),
                         track_uv=np.zeros((4, 2)), intrinsics=PAPER_INTRINSICS,
                         camera_position_world=np.zeros((5, 3)),
                         camera_rotation_world_from_camera=np.zeros((5, 3, 3)),
                         points_world=np.zeros((5, 3)), yaw_rad=np.zeros(5),
                         waypoints_world=np.zeros((2, 3)), segment_times_s=np.ones(1))


@pytest.fixture()
def dataset_dir(tmp_path):
    return write_dataset(tmp_path / 'ds', _records(), {})


def test_missing_folder_or_manifest(tmp_path, dataset_dir):
    with pytest.raises(DatasetFormatError, match='not a dataset folder'):
        load_dataset(tmp_path / 'nope')
    (dataset_dir / MANIFEST_NAME).unlink()
    with pytest.raises(DatasetFormatError, match=r'manifest\.json'):
        load_dataset(dataset_dir)


def test_truncated_arrays_file_is_detected(dataset_dir):
    path = dataset_dir / ARRAYS_NAME
    path.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(DatasetFormatError, match=r'trajectories\.npz.*checksum'):
        load_dataset(dataset_dir)


def test_foreign_manifest_is_refused(dataset_dir):
    (dataset_dir / MANIFEST_NAME).write_text(json.dumps({'format': 'coco', 'version': 1}))
    with pytest.raises(DatasetFormatError, match="format='coco'"):
        load_dataset(dataset_dir)
    (dataset_dir / MANIFEST_NAME).write_text('{"format": "uav-synth-data')
    with pytest.raises(DatasetFormatError, match='not valid JSON'):
        load_dataset(dataset_dir)


def test_future_version_is_refused(dataset_dir):
    manifest = json.loads((dataset_dir / MANIFEST_NAME).read_text())
    manifest['version'] = 99
    (dataset_dir / MANIFEST_NAME).write_text(json.dumps(manifest))
    with pytest.raises(DatasetFormatError, match='version 99'):
        load_dataset(dataset_dir)


def test_foreign_npz_with_matching_checksum_is_refused(dataset_dir):
    # A file that passes the checksum but lacks the arrays (a consistent but foreign file).
    import hashlib
    import io

    buffer = io.BytesIO()
    np.savez(buffer, something=np.zeros(3))
    data = buffer.getvalue()
    (dataset_dir / ARRAYS_NAME).write_bytes(data)
    manifest = json.loads((dataset_dir / MANIFEST_NAME).read_text())
    manifest['arrays_sha256'] = hashlib.sha256(data).hexdigest()
    (dataset_dir / MANIFEST_NAME).write_text(json.dumps(manifest))
    with pytest.raises(DatasetFormatError, match='missing arrays'):
        load_dataset(dataset_dir)


def test_wrong_count_in_manifest_is_refused(dataset_dir):
    manifest = json.loads((dataset_dir / MANIFEST_NAME).read_text())
    manifest['count'] = 4
    (dataset_dir / MANIFEST_NAME).write_text(json.dumps(manifest))
    with pytest.raises(DatasetFormatError, match='offsets'):
        load_dataset(dataset_dir)


def test_outputs_get_the_permissions_of_a_plain_open(tmp_path):
    import os

    from uav_common.files import atomic_directory, atomic_path, atomic_write_text
    from uav_synth.dataset import DATASET_OUTPUT

    umask = os.umask(0o022)
    try:
        written = atomic_write_text(tmp_path / 'a.txt', 'x')
        with atomic_path(tmp_path / 'b.bin') as tmp:
            tmp.write_bytes(b'y')
        with atomic_directory(tmp_path / 'folder', DATASET_OUTPUT) as folder:
            (folder / 'c').write_text('z')
    finally:
        os.umask(umask)
    assert written.stat().st_mode & 0o777 == 0o644
    assert (tmp_path / 'b.bin').stat().st_mode & 0o777 == 0o644
    assert (tmp_path / 'folder').stat().st_mode & 0o777 == 0o755


def test_npz_bytes_are_deterministic_and_load_back() -> None:
    import io

    from uav_synth.dataset import npz_bytes

    rng = np.random.default_rng(0)
    arrays = {'floats': rng.random((4000, 3)), 'ints': np.arange(10), 'empty': np.zeros((0, 3)),
              'flags': np.ones(5, dtype=bool), 'f32': rng.random(400_000).astype(np.float32),
              'strided': rng.random((10, 4))[:, ::2]}
    data = npz_bytes(arrays)
    assert data == npz_bytes(dict(arrays))
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        assert [i.filename for i in zf.infolist()] == [f'{n}.npy' for n in arrays]
        assert {i.compress_type for i in zf.infolist()} == {zipfile.ZIP_STORED}
    with np.load(io.BytesIO(data)) as loaded:
        assert list(loaded.files) == list(arrays)
        for name, array in arrays.items():
            assert loaded[name].dtype == array.dtype
            np.testing.assert_array_equal(loaded[name], array)


def _write_v1(folder, records) -> None:
    """A version 1 dataset, as the writer of version 1 stored it (float64, a camera pose and
    a planned row per frame, NaN rows where there is no plan, the stamps)."""
    import hashlib
    import io

    def cat(name, trailing):
        return np.concatenate([np.asarray(getattr(r, name), dtype=np.float64)
                               for r in records]).reshape(-1, *trailing)

    frames = [r.frames for r in records]
    arrays = {
        'index': np.array([r.index for r in records]), 'seed': np.array([r.seed for r in records]),
        'fps': np.array([r.fps for r in records]),
        'speed_mps': np.array([r.speed_mps for r in records]),
        'time_offset_s': np.array([r.time_offset_s for r in records]),
        'intrinsics': np.array([r.intrinsics.as_array() for r in records]),
        'has_planned': np.array([r.planned_points_world is not None for r in records]),
        'frame_offsets': np.concatenate([[0], np.cumsum(frames)]),
        'waypoint_offsets': np.concatenate([[0], np.cumsum([len(r.waypoints_world)
                                                             for r in records])]),
        'stamps_s': cat('stamps_s', ()), 'track_uv': cat('track_uv', (2,)),
        'points_world': cat('points_world', (3,)), 'yaw_rad': cat('yaw_rad', ()),
        'camera_position_world': cat('camera_position_world', (3,)),
        'camera_rotation_world_from_camera': cat('camera_rotation_world_from_camera', (3, 3)),
        'planned_points_world': np.concatenate([
            r.planned_points_world if r.planned_points_world is not None
            else np.full((r.frames, 3), np.nan) for r in records]),
        'waypoints_world': cat('waypoints_world', (3,)),
        'segment_times_s': cat('segment_times_s', ()),
    }
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    folder.mkdir()
    (folder / ARRAYS_NAME).write_bytes(buffer.getvalue())
    (folder / MANIFEST_NAME).write_text(json.dumps({
        'format': 'uav-synth-dataset', 'version': 1, 'count': len(records),
        'frames': sum(frames), 'arrays': ARRAYS_NAME,
        'arrays_sha256': hashlib.sha256(buffer.getvalue()).hexdigest(), 'config': {'v': 1}}))


def test_version_1_datasets_still_load_exactly(tmp_path):
    records = _records()
    _write_v1(tmp_path / 'v1', records)
    ds = load_dataset(tmp_path / 'v1')
    assert ds.config == {'v': 1} and len(ds) == 3
    for a, b in zip(records, ds, strict=True):
        _assert_same(a, b, stored=False)  # version 1 held float64: nothing was rounded
    # and written again, as version 2
    again = load_dataset(write_dataset(tmp_path / 'v2', ds, ds.config))
    for a, b in zip(records, again, strict=True):
        _assert_same(a, b)


def test_a_moving_camera_keeps_a_pose_per_frame_and_a_static_one_stores_one(tmp_path):
    from uav_synth.records import RecordArrays

    still, moving = make_record(0, 30, 3), make_record(1, 22, 4)
    turn = np.tile(np.eye(3), (22, 1, 1))
    turn[:, 0, 1] = np.linspace(0.0, 0.1, 22)
    moving = TrajectoryRecord(**{**vars(moving), 'camera_rotation_world_from_camera': turn})
    packed = RecordArrays.from_records([still, moving])
    assert packed.arrays['pose_offsets'].tolist() == [0, 1, 23]
    ds = load_dataset(write_dataset(tmp_path / 'ds', [still, moving], {}))
    _assert_same(still, ds[0])
    _assert_same(moving, ds[1])
    assert ds[0].camera_rotation_world_from_camera.strides[0] == 0  # one pose, broadcast


def test_stamps_other_than_k_over_fps_are_refused(tmp_path):
    record = make_record(0, 25, 3)
    odd = TrajectoryRecord(**{**vars(record), 'stamps_s': record.stamps_s * 1.01})
    with pytest.raises(DatasetFormatError, match='stamps_s must be k / fps'):
        write_dataset(tmp_path / 'ds', [odd], {})
    assert not (tmp_path / 'ds').exists()


def test_record_arrays_take_and_concatenate_keep_every_record() -> None:
    from uav_synth.records import RecordArrays

    records = [make_record(i, 20 + 3 * i, 2 + i % 5, planned=i % 2 == 1) for i in range(7)]
    packed = RecordArrays.from_records(records)
    order = [5, 0, 3, 3, 6]
    for a, b in zip([records[i] for i in order], packed.take(order), strict=True):
        _assert_same(a, b)
    parts = [RecordArrays.from_records(records[:2]), RecordArrays.empty(),
             RecordArrays.from_records(records[2:])]
    joined = RecordArrays.concatenate(parts)
    for name, array in packed.arrays.items():
        np.testing.assert_array_equal(joined.arrays[name], array, err_msg=name)
    assert len(packed.take([])) == 0 and packed.take([]).frames == 0
    assert packed[-1].index == 6 and [r.index for r in packed[1:3]] == [1, 2]
    with pytest.raises(IndexError):
        packed[7]
