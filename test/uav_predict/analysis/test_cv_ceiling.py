"""Tests of ``uav-predict cv-ceiling`` on constructed annotations and a generated dataset (run
as a user runs it)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np


def _write_track(path: Path, centres: np.ndarray) -> Path:
    """An Anti-UAV txt annotation file of 10x10 px boxes around ``centres [F, 2]``."""
    lines = [f'{x - 5:.3f},{y - 5:.3f},10,10' for x, y in centres]
    path.write_text('\n'.join(lines) + '\n', encoding='utf-8')
    return path


def _best(stdout: str, family: str) -> tuple[float, list[float]]:
    match = re.search(family + r' \S+ [-0-9.e+]+, factor ([0-9.]+): ratio ([0-9.]+) / '
                      r'([0-9.]+) / ([0-9.]+)', stdout)
    assert match, stdout
    return float(match.group(1)), [float(match.group(i)) for i in (2, 3, 4)]


def test_noisy_constant_velocity_keeps_the_full_extrapolation(uav_predict,
                                                              tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    frames = np.arange(600, dtype=float)[:, None]
    noisy = 100.0 + frames * np.array([2.0, 1.0]) + rng.normal(0.0, 1.0, (600, 2))
    result = uav_predict('cv-ceiling', str(_write_track(tmp_path / 'cv.txt', noisy)))
    for family in ('kalman_cv', 'weighted_line'):
        factor, _ = _best(result.stdout, family)
        assert abs(factor - 1.0) <= 0.1, result.stdout
    # exact constant velocity in white noise: the plain least-squares line is optimal, far
    # better than the default filter, which follows the noise as if the velocity changed
    assert 'weighted_line lambda 1, factor 1.00' in result.stdout
    ceiling = [float(v) for v in re.search(r'ceiling .*: ratio ([0-9.]+) / ([0-9.]+) / '
                                           r'([0-9.]+)', result.stdout).groups()]
    assert all(r < 0.7 for r in ceiling), result.stdout


def test_stop_and_go_motion_is_damped(uav_predict, tmp_path: Path) -> None:
    # moves of 10 frames at 2 px/frame, each followed by 10 frames at rest
    moving = (np.arange(600) // 10) % 2 == 0
    stop_go = 100.0 + np.cumsum(np.where(moving, 2.0, 0.0))[:, None] * np.array([1.0, 0.0])
    result = uav_predict('cv-ceiling', str(_write_track(tmp_path / 'stop_go.txt', stop_go)))
    factor, ratios = _best(result.stdout, 'kalman_cv')
    assert factor < 0.8 and ratios[2] < 0.9, result.stdout


def test_on_a_generated_dataset_prints_the_table(uav_predict, tiny_dataset: Path) -> None:
    result = uav_predict('cv-ceiling', str(tiny_dataset), '--subset', 'all')
    assert result.returncode == 0, result.stderr
    header = result.stdout.splitlines()[0]
    assert header.startswith('synthetic dataset ') and ' all windows; default Kalman filter FDE ' \
        in header and header.endswith(' px at 8/10/12'), result.stdout
    assert result.stdout.count('  best at 12: ') == 2
    assert _linear_map(result.stdout)


def test_bad_input_and_empty_subsets_give_one_line_errors(uav_predict, one_line,
                                                          tmp_path: Path) -> None:
    assert 'nowhere' in one_line(uav_predict('cv-ceiling', str(tmp_path / 'nowhere')),
                                 'cv-ceiling')
    bad = tmp_path / 'bad.txt'
    bad.write_text('1,2,3\n', encoding='utf-8')
    assert 'bad.txt' in one_line(uav_predict('cv-ceiling', str(bad)), 'cv-ceiling')
    short = _write_track(tmp_path / 'short.txt', 100.0 + np.arange(15.0)[:, None] * [2.0, 1.0])
    assert 'no clean windows' in one_line(uav_predict('cv-ceiling', str(short)), 'cv-ceiling')


def _linear_map(stdout: str) -> list[float]:
    match = re.search(r'linear map of the observed points .*: ratio ([0-9.]+) / ([0-9.]+) / '
                      r'([0-9.]+)', stdout)
    assert match, stdout
    return [float(v) for v in match.groups()]


def test_constant_acceleration_is_caught_by_the_linear_map_only(uav_predict,
                                                                tmp_path: Path) -> None:
    # 30 tracks, each with its own constant acceleration: the future is a quadratic, i.e.
    # linear, function of the observed points, which no constant-velocity filter extrapolates
    rng = np.random.default_rng(1)
    folder = tmp_path / 'accelerating'
    folder.mkdir()
    t = np.arange(60, dtype=float)[:, None]
    for index in range(30):
        velocity, accel = rng.uniform(-3, 3, 2), rng.uniform(-0.2, 0.2, 2)
        centres = 500.0 + velocity * t + 0.5 * accel * t**2 + rng.normal(0, 0.1, (60, 2))
        _write_track(folder / f'track{index:02d}.txt', centres)
    result = uav_predict('cv-ceiling', str(folder))
    ceiling = [float(v) for v in re.search(r'ceiling .*: ratio ([0-9.]+) / ([0-9.]+) / '
                                           r'([0-9.]+)', result.stdout).groups()]
    linear = _linear_map(result.stdout)
    assert all(a < 0.5 * b for a, b in zip(linear, ceiling, strict=True)), result.stdout


def test_linear_map_needs_enough_windows_and_folds(uav_predict, one_line,
                                                   tmp_path: Path) -> None:
    track = _write_track(tmp_path / 'few.txt', 100.0 + np.arange(40.0)[:, None] * [2.0, 1.0])
    # 5 windows, 5 folds
    assert 'too few for 5-fold' in one_line(uav_predict('cv-ceiling', str(track)), 'cv-ceiling')
    assert '--folds must be at least 2' in one_line(
        uav_predict('cv-ceiling', str(track), '--folds', '1'), 'cv-ceiling')
