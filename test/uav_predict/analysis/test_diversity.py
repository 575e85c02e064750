"""Tests of the ``uav-predict diversity`` command on real annotations and a written dataset."""

from __future__ import annotations

import csv
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from uav_common.sensors import ANTI_UAV_IR_INTRINSICS
from uav_predict.analysis.diversity import load_track_set
from uav_predict.cli import main
from uav_synth.dataset import TrajectoryRecord, write_dataset

PNG_MAGIC = b'\x89PNG\r\n\x1a\n'
REAL_SEQUENCES = ('20190925_130434_1_1.txt', '20190925_130434_1_5.txt')


def synthetic_dataset(path: Path, count: int = 30, frames: int = 80) -> Path:
    """A real uav_synth dataset of constructed curved tracks (no generator needed)."""
    rng = np.random.default_rng(0)
    records = []
    for index in range(count):
        turn = rng.uniform(-0.05, 0.05)  # rad/frame
        heading = rng.uniform(-math.pi, math.pi) + turn * np.arange(frames - 1)
        steps = rng.uniform(1.0, 5.0) * np.stack([np.cos(heading), np.sin(heading)], axis=1)
        track = np.array([320.0, 256.0]) + np.concatenate([[[0.0, 0.0]],
                                                          np.cumsum(steps, axis=0)])
        records.append(TrajectoryRecord(
            index=index, seed=0, fps=25.0, stamps_s=np.arange(frames) / 25.0, track_uv=track,
            intrinsics=ANTI_UAV_IR_INTRINSICS,
            camera_position_world=np.zeros((frames, 3)),
            camera_rotation_world_from_camera=np.repeat(np.eye(3)[None], frames, axis=0),
            points_world=np.ones((frames, 3)), yaw_rad=np.zeros(frames),
            waypoints_world=np.ones((2, 3)), segment_times_s=np.ones(1)))
    return write_dataset(path, records, {'constructed': True})


@pytest.fixture
def real_folder(shared_data: Path, tmp_path: Path) -> Path:
    """Two real Anti-UAV410 val sequences (with their att/ flags) in a folder of their own."""
    folder = tmp_path / 'real'
    (folder / 'att').mkdir(parents=True)
    for name in REAL_SEQUENCES:
        shutil.copy(shared_data / 'anti_uav410' / 'val' / name, folder / name)
        shutil.copy(shared_data / 'anti_uav410' / 'val' / 'att' / name, folder / 'att' / name)
    return folder


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline='', encoding='utf-8') as handle:
        return list(csv.DictReader(handle))


def assert_png(path: Path) -> None:
    assert path.is_file(), f'{path.name} missing'
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC and len(data) > 10_000, f'{path.name} is not a real PNG'


def test_autodetect_reads_datasets_and_annotations(real_folder: Path, tmp_path: Path) -> None:
    synth = load_track_set(synthetic_dataset(tmp_path / 'synth', count=5))
    assert synth.kind == 'synthetic' and len(synth.tracks) == 5
    assert synth.fps == (25.0,) and synth.image_sizes_px == ((640, 512),)
    real = load_track_set(real_folder)
    assert real.kind == 'annotations' and real.name == 'real'
    for track in real.tracks:
        assert track.ndim == 2 and track.shape[1] == 2 and np.isfinite(track).all()


def test_cli_on_real_annotations_writes_figure_and_shares(real_folder: Path,
                                                          tmp_path: Path) -> None:
    out = tmp_path / 'out'
    code = main(['diversity', '--data', str(real_folder), '--out', str(out), '--prototypes', '4',
                 '--seed', '3'])
    assert code == 0
    assert_png(out / 'diversity_real.png')
    rows = read_csv(out / 'prototypes.csv')
    assert {r['fit'] for r in rows} == {'own'} and len(rows) == 4
    assert sum(float(r['share']) for r in rows) == pytest.approx(1.0, abs=1e-5)
    assert not (out / 'comparison.csv').exists()


def test_cli_compares_synthetic_with_real(real_folder: Path, tmp_path: Path) -> None:
    synth = synthetic_dataset(tmp_path / 'synth')
    out = tmp_path / 'cmp'
    code = main(['diversity', '--data', str(synth), '--data', str(real_folder), '--out', str(out),
                 '--prototypes', '4'])
    assert code == 0
    for name in ('diversity_synth', 'diversity_real', 'comparison_prototypes',
                 'comparison_speed', 'comparison_acceleration', 'comparison_turning',
                 'comparison_track_length'):
        assert_png(out / f'{name}.png')
    shares = read_csv(out / 'prototypes.csv')
    for fit in ('own', 'union'):
        for name in ('synth', 'real'):
            rows = [r for r in shares if r['fit'] == fit and r['input'] == name]
            assert len(rows) == 4, (fit, name)
            assert sum(float(r['share']) for r in rows) == pytest.approx(1.0, abs=1e-5)
    comparison = read_csv(out / 'comparison.csv')
    quantities = [r['quantity'] for r in comparison]
    assert quantities == ['speed', 'acceleration', 'turning', 'track_length',
                          'prototype_shares']
    for row in comparison:
        assert row['reference'] == 'synth' and row['other'] == 'real'
        assert 0.0 <= float(row['js_divergence_bits']) <= 1.0
    # Every synthetic track is 80 frames; real runs are not, so the lengths must differ.
    assert float(comparison[3]['js_divergence_bits']) > 0.1
    report = (out / 'comparison.md').read_text(encoding='utf-8')
    assert '| synth | real | speed |' in report and 'fps 25' in report


def test_augment_adds_label_artefacts_to_synthetic_inputs_only(real_folder: Path,
                                                                tmp_path: Path) -> None:
    synth = synthetic_dataset(tmp_path / 'synth', frames=90)
    config = tmp_path / 'train.yaml'
    # white noise, as in the paper recipe (the shipped defaults correlate it)
    config.write_text('augment:\n  noise_sigma_px: [2.0, 2.0]\n  interpolation_fraction: 0.0\n'
                      '  jump_fraction: 0.0\n  noise_correlation_frames: [0.0, 0.0]\n',
                      encoding='utf-8')
    rows = {}
    for label, extra in (('plain', []), ('augmented', ['--augment', str(config)])):
        out = tmp_path / label
        assert main(['diversity', '--data', str(synth), '--data', str(real_folder), '--out',
                     str(out), '--prototypes', '3', *extra]) == 0
        rows[label] = {r['quantity']: r for r in read_csv(out / 'comparison.csv')}
    # Real tracks are unchanged (same count); synthetic tracks lose the 10-frame remainder.
    assert rows['plain']['speed']['count_other'] == rows['augmented']['speed']['count_other']
    assert int(rows['augmented']['track_length']['median_reference']) == 80
    # 2 px white noise: the second difference has sigma sqrt(6) * 2 = 4.9 px per axis, and the
    # median of its 2D norm is 4.9 * sqrt(2 ln 2) = 5.8 px / frame^2 (Rayleigh).
    plain = float(rows['plain']['acceleration']['median_reference'])
    noisy = float(rows['augmented']['acceleration']['median_reference'])
    assert plain < 0.5 and 5.0 < noisy < 6.6


def test_fit_on_one_input(real_folder: Path, tmp_path: Path) -> None:
    synth = synthetic_dataset(tmp_path / 'synth')
    out = tmp_path / 'cmp'
    code = main(['diversity', '--data', str(synth), '--data', str(real_folder), '--out', str(out),
                 '--prototypes', '3', '--fit-on', 'real', '--name', 'sim', '--name', 'real'])
    assert code == 0
    fits = {r['fit'] for r in read_csv(out / 'prototypes.csv')}
    assert fits == {'own', 'real'}


def test_missing_input_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                        ) -> None:
    code = main(['diversity', '--data', str(tmp_path / 'nowhere'), '--out', str(tmp_path)])
    assert code == 2
    assert 'nowhere' in capsys.readouterr().err


def test_too_little_data_is_a_clear_error(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    short = tmp_path / 'short.txt'
    short.write_text(''.join(f'{10 + i},20,4,4\n' for i in range(25)), encoding='utf-8')
    code = main(['diversity', '--data', str(short), '--out', str(tmp_path / 'o')])
    assert code == 2
    assert 'too few' in capsys.readouterr().err


def test_unknown_fit_on_is_a_clear_error(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    synth = synthetic_dataset(tmp_path / 'synth', count=3)
    code = main(['diversity', '--data', str(synth), '--data', str(synth), '--out',
                 str(tmp_path / 'o'), '--fit-on', 'nope'])
    assert code == 2
    assert '--fit-on' in capsys.readouterr().err


def test_corrupt_dataset_is_a_clear_error(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    synth = synthetic_dataset(tmp_path / 'synth', count=3)
    arrays = synth / 'trajectories.npz'
    arrays.write_bytes(arrays.read_bytes()[:100])
    code = main(['diversity', '--data', str(synth), '--out', str(tmp_path / 'o')])
    assert code == 2
    assert 'trajectories.npz' in capsys.readouterr().err


def test_unwritable_output_is_a_clear_error(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    synth = synthetic_dataset(tmp_path / 'synth', count=3)
    blocker = tmp_path / 'file'
    blocker.write_text('not a folder', encoding='utf-8')
    code = main(['diversity', '--data', str(synth), '--out', str(blocker / 'out'),
                 '--prototypes', '2'])
    assert code == 2
    assert 'file' in capsys.readouterr().err
