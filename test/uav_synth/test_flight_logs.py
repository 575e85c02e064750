"""``uav-synth project-flights`` and ``label-dataset``: flight logs and datasets as annotations.

The annotations are read back with the real Anti-UAV reader and scored by the real
``uav-predict evaluate``; the projection is checked against the camera model directly.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from digests import digest

from uav_common.errors import EXCERPT_CHARS
from uav_common.label_styles import STYLES
from uav_common.sensors import Intrinsics
from uav_predict.data.annotations import read_annotations, read_sequence
from uav_synth.camera import Camera, rotation_from_heading_inclination
from uav_synth.cli import main
from uav_synth.dataset import load_dataset
from uav_synth.flight_logs import ProjectionConfig, fit_distance_m, read_flight_log
from uav_synth.label_styles import expected_zero_step_fraction, measure_style_evidence
from uav_synth.labelled_sequences import RECORD_NAME, SENSORS

RATE_HZ = 200.0


def _write_circle(path: Path, *, seconds: float = 12.0, radius_m: float = 3.0,
                  speed_mps: float = 2.0) -> Path:
    """A log of a circle flown at constant speed (and a slow climb), poses at 200 Hz."""
    t = np.arange(int(seconds * RATE_HZ)) / RATE_HZ
    angle = speed_mps / radius_m * t
    lines = ['# timestamp(s) tx ty tz qx qy qz qw']
    for ti, a in zip(t, angle, strict=True):
        x, y, z = 1.0 + radius_m * np.cos(a), -2.0 + radius_m * np.sin(a), 1.5 + 0.05 * ti
        lines.append(f'{1000.0 + ti:.5f} {x:.6f} {y:.6f} {z:.6f} 0 0 0 1')
    path.write_text('\n'.join(lines) + '\n', encoding='utf-8')
    return path


@pytest.fixture
def circle_log(tmp_path) -> Path:
    return _write_circle(tmp_path / 'circle.txt')


def _project(log: Path | str, out: Path, *extra: str, seed: int = 3) -> int:
    return main(['project-flights', str(log), '--out', str(out), '--seed', str(seed), *extra])


def _record(out: Path) -> dict:
    return yaml.safe_load((out / RECORD_NAME).read_text(encoding='utf-8'))


def _camera(entry: dict) -> Camera:
    k = entry['intrinsics']
    intrinsics = Intrinsics(k['width_px'], k['height_px'], k['fx_px'], k['fy_px'], k['cx_px'],
                            k['cy_px'], tuple(k['distortion']))
    return Camera(intrinsics, np.array(entry['position_world_m']),
                  np.array(entry['rotation_world_from_camera']))


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob('*'))
            if p.is_file()}


def test_exact_centres_are_the_direct_projection_of_the_resampled_log(tmp_path, circle_log):
    out = tmp_path / 'out'
    assert _project(circle_log, out, '--cameras', '3', '--fps', '25') == 0
    record = _record(out)
    assert record['source_files'] == ['circle.txt'] and record['style'] == 'exact'
    log = read_flight_log(circle_log)
    frames = int(np.floor((log.stamps_s[-1] - log.stamps_s[0]) * 25 + 1e-9)) + 1
    stamps = log.stamps_s[0] + np.arange(frames) / 25
    points = np.stack([np.interp(stamps, log.stamps_s, log.positions_world[:, j])
                       for j in range(3)], axis=1)
    assert [s['name'] for s in record['sequences']] == [f'circle_cam{k}' for k in range(3)]
    for entry in record['sequences']:
        sequence = read_sequence(out / entry['name'] / 'IR_label.json')
        assert sequence.image_size_px == (640, 512) and sequence.frames == frames
        expected, visible = _camera(entry['camera']).project(points)
        assert visible.all()
        np.testing.assert_allclose(sequence.centers_px, expected, rtol=0, atol=1e-9)
        # the default distance is the fitting one: the track touches the 10 % margin
        margin = np.minimum.reduce([expected[:, 0] - 64, 576 - expected[:, 0],
                                    expected[:, 1] - 51.2, 460.8 - expected[:, 1]])
        assert margin.min() == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize('style', [*STYLES, 'mixture'])
def test_every_present_label_is_inside_the_image(tmp_path, circle_log, style):
    out = tmp_path / 'out'
    assert _project(circle_log, out, '--style', style, '--margin', '0.01') == 0
    for sequence in read_annotations(out):
        present = sequence.centers_px[sequence.present]
        assert len(present) == sequence.frames
        assert np.all((present >= 0) & (present < np.array([640, 512])))
    if style == 'rounded':
        assert all(measure_style_evidence(s.centers_px).half_integer_fraction == 1.0
                   for s in read_annotations(out))


def test_far_cameras_give_small_targets_and_eo_gives_rgb_files(tmp_path, circle_log):
    out = tmp_path / 'out'
    assert _project(circle_log, out, '--sensor', 'eo', '--distance-m', '60', '120') == 0
    record = _record(out)
    for entry in record['sequences']:
        assert 60 <= entry['camera']['distance_m'] <= 120
        assert entry['camera']['fit_distance_m'] < 60
        sequence = read_sequence(out / entry['name'] / 'RGB_label.json')
        assert sequence.image_size_px == (1920, 1080)
    rects = json.loads((out / 'circle_cam0' / 'RGB_label.json').read_text())['gt_rect']
    sizes = np.array([r[2] for r in rects])
    # a 0.5 m drone 60-120 m away through f = 2100 px: 8.75-17.5 px, and never below 2 px
    assert np.all((sizes >= 2.0) & (sizes <= 2100 * 0.5 / 55))


def test_uav_predict_evaluate_scores_the_projected_flights(tmp_path, circle_log):
    out, evaluation = tmp_path / 'out', tmp_path / 'eval'
    assert _project(circle_log, out, '--style', 'mixture', '--cameras', '2') == 0
    result = subprocess.run(
        [sys.executable, '-m', 'uav_predict.cli', 'evaluate', '--annotations', str(out),
         '--models', 'kalman_cv,linear', '--out', str(evaluation), '--examples', '0',
         '--no-progress'], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    lines = (evaluation / 'metrics.csv').read_text().splitlines()
    header = lines[0].split(',')
    rows = [dict(zip(header, line.split(','), strict=True)) for line in lines[1:]]
    assert {row['model'] for row in rows} == {'kalman_cv', 'linear'}
    assert all(int(row['windows']) > 0 for row in rows)


def test_the_same_seed_gives_byte_identical_output(tmp_path, circle_log):
    a, b, c = tmp_path / 'a', tmp_path / 'b', tmp_path / 'c'
    for folder, seed in ((a, 5), (b, 5), (c, 6)):
        assert _project(circle_log, folder, '--style', 'mixture', seed=seed) == 0
    assert _files(a) == _files(b)
    assert _files(a) != _files(c)


def test_a_flight_keeps_its_cameras_whatever_else_is_projected(tmp_path, circle_log):
    other = _write_circle(tmp_path / 'wide.txt', radius_m=6.0)
    alone, together = tmp_path / 'alone', tmp_path / 'together'
    assert _project(circle_log, alone) == 0
    assert main(['project-flights', str(other), str(circle_log), '--out', str(together),
                 '--seed', '3']) == 0
    for k in range(4):
        name = f'circle_cam{k}/IR_label.json'
        assert (alone / name).read_bytes() == (together / name).read_bytes()


@pytest.mark.parametrize('content, expected', [
    ('# header\n1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 1\n', 'line 3: expected 8 values'),
    ('1.0 0 0 0 0 0 0 1\n2.0 0 zero 0 0 0 0 1\n', 'line 2: not a number'),
    ('1.0 0 0 0 0 0 0 1\n1.0 0 0 0 0 0 0 1\n', 'line 2: timestamp 1.0 does not increase'),
    ('1.0 0 0 0 0 0 0 1\n2.0 0 nan 0 0 0 0 1\n', 'line 2: non-finite value'),
    ('# only a comment\n1.0 0 0 0 0 0 0 1\n', '1 pose(s)'),
    ('1.0 0 0 0 0 0 0 1\n2.0 ' + 'x' * 10000 + ' 0 0 0 0 0 0\n', 'line 2: not a number'),
])
def test_a_bad_log_is_a_one_line_error_naming_file_and_line(tmp_path, capsys, content,
                                                            expected):
    log = tmp_path / 'bad.txt'
    log.write_text(content, encoding='utf-8')
    assert _project(log, tmp_path / 'out') == 2
    error = capsys.readouterr().err.strip()
    assert '\n' not in error and str(log) in error and expected in error
    assert len(error) < len(str(log)) + 200 + EXCERPT_CHARS
    assert not (tmp_path / 'out').exists()


def test_bad_inputs_and_foreign_outputs_are_refused(tmp_path, capsys, circle_log):
    assert _project(tmp_path / 'missing.txt', tmp_path / 'out') == 2
    assert 'flight log not found' in capsys.readouterr().err
    (tmp_path / 'empty').mkdir()
    assert _project(tmp_path / 'empty', tmp_path / 'out') == 2
    assert 'no flight logs' in capsys.readouterr().err
    foreign = tmp_path / 'foreign'
    foreign.mkdir()
    (foreign / 'notes.txt').write_text('mine')
    assert _project(circle_log, foreign, '--overwrite') == 2
    assert 'refusing to overwrite' in capsys.readouterr().err
    assert (foreign / 'notes.txt').read_text() == 'mine'
    out = tmp_path / 'out'
    assert _project(circle_log, out) == 0
    assert _project(circle_log, out) == 2  # exists
    assert _project(circle_log, out, '--overwrite', '--cameras', '1') == 0
    assert sorted(p.name for p in out.iterdir()) == ['circle_cam0', RECORD_NAME]
    assert _project(circle_log, tmp_path / 'o2', '--cameras', '0') == 2
    assert 'cameras=0 is invalid' in capsys.readouterr().err


def test_the_fitting_distance_is_the_least_one_that_fits():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(200, 3)) * np.array([4.0, 2.0, 1.0])
    center = (points.min(axis=0) + points.max(axis=0)) / 2
    config = ProjectionConfig()
    rotation = rotation_from_heading_inclination(0.7, 0.2)
    intrinsics = SENSORS['ir'][0]
    d = fit_distance_m(points, center, rotation, intrinsics, margin_fraction=0.1,
                       min_depth_m=config.min_depth_m)
    for scale, inside in ((1.0 + 1e-9, True), (0.99, False)):
        camera = Camera(intrinsics, center - scale * d * rotation[:, 2], rotation)
        uv, visible = camera.project(points)
        within = (visible & (uv[:, 0] >= 64 - 1e-6) & (uv[:, 0] <= 576 + 1e-6)
                  & (uv[:, 1] >= 51.2 - 1e-6) & (uv[:, 1] <= 460.8 + 1e-6))
        assert within.all() == inside


def test_label_dataset_writes_a_synthetic_dataset_as_annotations(tmp_path, capsys):
    config = tmp_path / 'ir.yaml'
    config.write_text('camera:\n  sensor: anti_uav_ir\n', encoding='utf-8')
    dataset = tmp_path / 'ds'
    assert main(['generate', '--count', '4', '--seed', '2', '--out', str(dataset),
                 '--config', str(config), '--workers', '1', '--no-progress']) == 0
    records = load_dataset(dataset).records
    out = tmp_path / 'held'
    assert main(['label-dataset', str(dataset), '--out', str(out), '--style', 'held',
                 '--seed', '1']) == 0
    record = _record(out)
    assert record['dataset'] == 'ds' and record['sensor'] == 'ir'
    assert len(record['sequences']) == 4
    for entry, source in zip(record['sequences'], records, strict=True):
        sequence = read_sequence(out / entry['name'] / 'IR_label.json')
        assert sequence.present.all() and sequence.frames == source.frames
        held = np.all(np.diff(sequence.centers_px, axis=0) == 0, axis=1)
        # every label is the truth of its own or an earlier frame of the same run
        assert np.all(np.min(np.linalg.norm(
            sequence.centers_px[:, None] - source.track_uv[None], axis=2), axis=1) < 1e-9)
        parameters = entry['runs'][0]
        assert held.mean() == pytest.approx(expected_zero_step_fraction(
            parameters['hold_probability'], parameters['max_run_frames']), abs=0.2)
    # exact labels of a dataset are its tracks
    exact = tmp_path / 'exact'
    assert main(['label-dataset', str(dataset), '--out', str(exact), '--seed', '1']) == 0
    for source in records:
        sequence = read_sequence(exact / f'track_{source.index:06d}' / 'IR_label.json')
        np.testing.assert_allclose(sequence.centers_px, source.track_uv, rtol=0, atol=1e-9)
    # an EO image is larger than every IR track: nothing is skipped, RGB files are written
    assert main(['label-dataset', str(dataset), '--out', str(tmp_path / 'eo'), '--sensor',
                 'eo']) == 0
    assert len(list((tmp_path / 'eo').rglob('RGB_label.json'))) == 4


@pytest.mark.data
def test_a_real_euroc_flight_keeps_what_each_style_promises(tmp_path, shared_data):
    log = shared_data / 'flights_3d' / 'euroc_mav' / 'V2_01_easy.txt'
    if not log.is_file():
        pytest.skip(f'EuRoC flight not found at {log}')
    exact_steps: dict[str, float] = {}
    exact: dict[str, np.ndarray] = {}
    for style in (*STYLES, 'slow+held'):
        out = tmp_path / style
        # EO: the flight moves about 1.8 px per frame at the fitting distance (0.6 px in IR)
        assert _project(log, out, '--style', style, '--cameras', '2', '--sensor', 'eo',
                        seed=0) == 0
        record = _record(out)
        for entry in record['sequences']:
            sequence = read_sequence(out / entry['name'] / 'RGB_label.json')
            assert sequence.present.all()
            evidence = measure_style_evidence(sequence.centers_px)
            parameters = entry['runs'][0]
            if style == 'exact':
                assert evidence.zero_step_fraction == 0.0
                exact_steps[entry['name']] = evidence.median_step_px
                exact[entry['name']] = sequence.centers_px
            elif style == 'rounded':
                assert evidence.half_integer_fraction == 1.0
            elif style == 'held':
                assert evidence.zero_step_fraction == pytest.approx(expected_zero_step_fraction(
                    parameters['hold_probability'], parameters['max_run_frames']), abs=0.03)
            elif style == 'fps_converted':
                assert evidence.zero_step_fraction == pytest.approx(
                    1 - parameters['source_fps'] / 30.0, abs=0.002)
            elif style == 'keyframed':
                assert evidence.zero_step_fraction == 0.0
            elif style == 'slow':
                assert evidence.median_step_px == pytest.approx(
                    min(parameters['median_step_px'], exact_steps[entry['name']]), rel=1e-6)
                assert 0.2 <= evidence.median_step_px <= 2.0 and parameters['scale'] < 1
            elif style == 'detected':
                error = sequence.centers_px - exact[entry['name']]
                rects = json.loads((out / entry['name'] / 'RGB_label.json').read_text())
                sizes = np.array(rects['gt_rect'], dtype=float)[:, 2:]  # [F, 2] w, h px
                unit = error / (parameters['noise_fraction'] * sizes)
                assert 0.01 <= parameters['noise_fraction'] <= 0.05
                assert 0.7 < unit.std() < 1.3 and evidence.zero_step_fraction == 0.0
            else:  # slow+held: held labels of the slowed track
                assert entry['style'] == 'slow+held' and parameters['scale'] < 1
                assert evidence.zero_step_fraction == pytest.approx(expected_zero_step_fraction(
                    parameters['hold_probability'], parameters['max_run_frames']), abs=0.03)


def _files_digest(folder: Path) -> str:
    return digest(*(name.encode() + b'\0' + content for name, content in _files(folder).items()))


#: Digests of the outputs of ``project-flights`` (circle log, seed 3) and ``label-dataset``
#: (a 3-track dataset of seed 2, label seed 1) per style: the files of a seed never change.
_PINNED_OUTPUTS = {
    'project-flights mixture': '3cf9f30359f211ac',
    'project-flights rounded': '784fcfd37d998aa1',
    'project-flights held': '4aeabd498c88cd8e',
    'project-flights slow+held': 'eac560b2b75c024a',
    'label-dataset held': 'dfbb22ffa6e678ad',
    'label-dataset rounded': '92f45a79f007661f',
    'label-dataset fps_converted+slow': '2281e6b4b4776581',
    'label-dataset mixture': '41b2eef5151195bc',
}


def test_the_outputs_of_a_seed_are_pinned(tmp_path, circle_log, capsys):
    config = tmp_path / 'ir.yaml'
    config.write_text('camera:\n  sensor: anti_uav_ir\n', encoding='utf-8')
    dataset = tmp_path / 'ds'
    assert main(['generate', '--count', '3', '--seed', '2', '--out', str(dataset),
                 '--config', str(config), '--workers', '1', '--no-progress']) == 0
    digests = {}
    for name in _PINNED_OUTPUTS:
        command, style = name.split()
        out = tmp_path / f'{command}_{style}'
        if command == 'project-flights':
            assert _project(circle_log, out, '--style', style, '--cameras', '2') == 0
        else:
            assert main(['label-dataset', str(dataset), '--out', str(out), '--style', style,
                         '--seed', '1']) == 0
        digests[name] = _files_digest(out)
    printed = capsys.readouterr().out.replace(str(tmp_path), 'TMP').splitlines()
    assert digests == _PINNED_OUTPUTS
    assert printed[2:] == [
        f'wrote 2 sequences (1 flights x 2 cameras, style {style}) to TMP/project-flights_{style}'
        for style in ('mixture', 'rounded', 'held', 'slow+held')] + [
        f'wrote 3 sequences (style {style}, ir) to TMP/label-dataset_{style}'
        for style in ('held', 'rounded', 'fps_converted+slow', 'mixture')]
