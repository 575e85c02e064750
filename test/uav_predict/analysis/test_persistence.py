"""Tests of ``uav-predict persistence`` on constructed annotations and a generated dataset (run
as a user runs it)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np


def _figure(uav_predict, path: Path, pattern: str) -> float:
    """The number ``pattern``'s group captures in the command's output on ``path``."""
    result = uav_predict('persistence', str(path))
    assert result.returncode == 0, result.stderr
    match = re.search(pattern, result.stdout)
    assert match, result.stdout
    return float(match.group(1))


def _persistence(uav_predict, path: Path) -> float:
    return _figure(uav_predict, path, r'a \(all clean windows\) = ([-0-9.]+)')


def test_constant_velocity_persists_and_stop_and_go_does_not(uav_predict, write_track,
                                                              tmp_path: Path) -> None:
    frames = np.arange(400, dtype=float)[:, None]
    straight = 100.0 + frames * np.array([2.0, 1.0])
    assert abs(_persistence(uav_predict, write_track(tmp_path / 'cv.txt', straight))
               - 1.0) < 0.01  # the filter's velocity converges within the window
    # Moves of 10 frames at 2 px/frame, each followed by 10 frames at rest: what continues of
    # an extrapolated move is on average far below the extrapolation.
    moving = (np.arange(400) // 10) % 2 == 0
    stop_go = 100.0 + np.cumsum(np.where(moving, 2.0, 0.0))[:, None] * np.array([1.0, 0.0])
    a = _persistence(uav_predict, write_track(tmp_path / 'stop_go.txt', stop_go))
    assert 0.0 < a < 0.6


def test_image_position_breakdown_and_plot(uav_predict, write_track, tmp_path: Path) -> None:
    """Annotations give the image frame: tracks moving away from the centre that stop, and
    tracks moving towards it that keep going, land in the matching cells; --plot writes a PNG."""
    frames = np.arange(400)
    # towards the centre (320, 256) of a 640x512 image from the left edge, at constant speed
    towards = np.stack([20.0 + 0.7 * frames, np.full(400, 256.0)], axis=1)
    # away from it, in moves of 10 frames followed by 10 frames at rest
    moving = (frames // 10) % 2 == 0
    away = np.stack([330.0 + np.cumsum(np.where(moving, 0.6, 0.0)), np.full(400, 256.0)], axis=1)
    folder = tmp_path / 'ann'
    folder.mkdir()
    write_track(folder / 'towards.txt', towards)
    write_track(folder / 'away.txt', away)
    png = tmp_path / 'persistence.png'
    result = uav_predict('persistence', str(folder), '--plot', str(png))
    assert result.returncode == 0, result.stderr
    cells = dict(re.findall(r'(towards|across|away) n=\d+ a=([-0-9.]+)', result.stdout))
    assert float(cells['towards']) > 0.95 and float(cells['away']) < 0.6, result.stdout
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_on_a_generated_dataset_prints_the_table(uav_predict, tiny_dataset: Path) -> None:
    result = uav_predict('persistence', str(tiny_dataset))
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert re.fullmatch(r'synthetic dataset .*: \d+ clean windows of \d+', lines[0]), lines[0]
    assert lines[1].startswith('  a (all clean windows) = '), result.stdout


def test_bad_input_and_unwritable_plot_give_one_line_errors(uav_predict, one_line, write_track,
                                                            tmp_path: Path) -> None:
    assert 'nowhere' in one_line(uav_predict('persistence', str(tmp_path / 'nowhere')),
                                 'persistence')
    bad = tmp_path / 'bad.txt'
    bad.write_text('1,2,3\n', encoding='utf-8')
    assert 'bad.txt' in one_line(uav_predict('persistence', str(bad)), 'persistence')
    good = write_track(tmp_path / 'cv.txt', 100.0 + np.arange(60.0)[:, None] * [2.0, 1.0])
    assert '--horizon' in one_line(uav_predict('persistence', str(good), '--horizon', '13'),
                                   'persistence')
    target = good / 'plot.png'  # below a file: cannot be created
    one_line(uav_predict('persistence', str(good), '--plot', str(target)), 'persistence')
    assert not target.exists()


def _slope(uav_predict, path: Path) -> float:
    return _figure(uav_predict, path, r'speed-change slope: share = [-0-9.]+ \+ ([-0-9.]+)')


def test_speed_change_slope_tells_persistent_from_oscillating_speed(uav_predict, write_track,
                                                                      tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    # Speed ramps that last (a triangle wave: 60 frames of constant acceleration, then 60 of
    # constant deceleration): what sped up keeps speeding up.
    t = np.arange(840, dtype=float)
    speed = 4.0 + 2.0 * np.abs((t / 60.0) % 2.0 - 1.0)
    track = 100.0 + np.cumsum(speed)[:, None] * np.array([1.0, 0.5])
    assert _slope(uav_predict, write_track(tmp_path / 'ramps.txt', track)) > 0.8
    # Speed oscillating with a 16-frame period: what sped up in the observed frames slows down
    # in the future ones.
    speed = 4.0 + 1.0 * np.sin(2 * np.pi * t / 16.0 + rng.uniform(0, 2 * np.pi))
    track = 100.0 + np.cumsum(speed)[:, None] * np.array([1.0, 0.5])
    assert _slope(uav_predict, write_track(tmp_path / 'oscillating.txt', track)) < -0.3
