"""Tests of ``uav-predict ratio-ci`` on constructed annotations and a generated dataset (run as
a user runs it)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np


def _write_track(path: Path, centres: np.ndarray) -> Path:
    """An Anti-UAV txt annotation file of 10x10 px boxes around ``centres [F, 2]``."""
    lines = [f'{x - 5:.3f},{y - 5:.3f},10,10' for x, y in centres]
    path.write_text('\n'.join(lines) + '\n', encoding='utf-8')
    return path


def _rows(stdout: str) -> dict[tuple[str, int], tuple[float, float, float, float, int]]:
    pattern = (r'(all|clean)\s+@\s*(\d+): ratio ([0-9.]+)\s+95% CI ([0-9.]+)-([0-9.]+)\s+'
               r'P\(ratio < 1\) ([0-9.]+)\s+\((\d+) windows, (\d+) blocks\)')
    return {(m[0], int(m[1])): (float(m[2]), float(m[3]), float(m[4]), float(m[5]), int(m[7]))
            for m in re.findall(pattern, stdout)}


def test_intervals_bracket_the_ratio_and_blocks_follow_the_windows(uav_predict,
                                                                   tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    frames = np.arange(400, dtype=float)[:, None]
    for k in range(2):
        track = 100.0 + frames * np.array([2.0, 1.0 + k]) + rng.normal(0, 0.5, (400, 2))
        _write_track(tmp_path / f'cv{k}.txt', track)
    # The zero-velocity predictor against the filter on constant-velocity tracks: far worse,
    # in every bootstrap draw.
    result = uav_predict('ratio-ci', str(tmp_path), '--models', 'last_point,kalman_cv',
                         '--draws', '300')
    assert result.returncode == 0, result.stderr
    rows = _rows(result.stdout)
    assert set(rows) == {(s, h) for s in ('all', 'clean') for h in (8, 10, 12)}
    for ratio, low, high, better, blocks in rows.values():
        assert low <= ratio <= high and ratio > 3.0 and better == 0.0
        assert blocks == 2 * 20  # 77 windows per track, in blocks of 4
    # A model against itself: exactly 1, with no spread.
    same = _rows(uav_predict('ratio-ci', str(tmp_path), '--models', 'kalman_cv,kalman_cv',
                             '--draws', '50', '--block', '1').stdout)
    assert len(same) == 6
    assert all(r[:3] == (1.0, 1.0, 1.0) and r[4] == 154 for r in same.values())
    # Whole sequences as blocks: two of them.
    whole = _rows(uav_predict('ratio-ci', str(tmp_path), '--models', 'last_point,kalman_cv',
                              '--draws', '50', '--block', '0').stdout)
    assert {r[4] for r in whole.values()} == {2}


def test_on_a_generated_dataset_prints_the_table(uav_predict, tiny_dataset: Path) -> None:
    result = uav_predict('ratio-ci', str(tiny_dataset), '--models', 'last_point,kalman_cv',
                         '--draws', '50')
    assert result.returncode == 0, result.stderr
    header = result.stdout.splitlines()[0]
    assert header.startswith('synthetic dataset ') and header.endswith(': last_point / kalman_cv')
    assert len(_rows(result.stdout)) == 6, result.stdout


def test_bad_input_gives_a_one_line_error(uav_predict, one_line, tmp_path: Path) -> None:
    line = one_line(uav_predict('ratio-ci', str(tmp_path / 'nowhere'), '--models',
                                'last_point,kalman_cv'), 'ratio-ci')
    assert 'nowhere' in line
    bad = tmp_path / 'bad.txt'
    bad.write_text('1,2,3\n', encoding='utf-8')
    line = one_line(uav_predict('ratio-ci', str(bad), '--models', 'last_point,kalman_cv'),
                    'ratio-ci')
    assert 'bad.txt' in line
    assert 'exactly two' in one_line(uav_predict('ratio-ci', str(bad), '--models', 'kalman_cv'),
                                     'ratio-ci')
    assert 'nonsense' in one_line(uav_predict('ratio-ci', str(bad), '--models',
                                              'kalman_cv,nonsense'), 'ratio-ci')
    assert '--draws' in one_line(uav_predict('ratio-ci', str(bad), '--draws', '0'), 'ratio-ci')


def test_two_model_folders_are_compared(uav_predict, tmp_path: Path) -> None:
    import torch

    from uav_predict.checkpoint import save_checkpoint
    from uav_predict.model import MdnLstm, ModelConfig

    folders = []
    for seed in (0, 1):
        torch.manual_seed(seed)
        folder = tmp_path / f'model{seed}'
        folder.mkdir()
        save_checkpoint(folder / 'model.pt', MdnLstm(ModelConfig(
            embedding_size=8, hidden_size=8, head_size=8, components=1)))
        folders.append(str(folder))
    rng = np.random.default_rng(1)
    frames = np.arange(200, dtype=float)[:, None]
    data = _write_track(tmp_path / 'cv.txt', 100.0 + frames * np.array([2.0, 1.0])
                        + rng.normal(0, 0.5, (200, 2)))
    same = uav_predict('ratio-ci', str(data), '--models', 'rnn_mdn,rnn_mdn', '--model',
                       folders[0], '--reference-model', folders[0], '--draws', '50')
    assert same.returncode == 0, same.stderr
    rows = _rows(same.stdout)
    assert len(rows) == 6 and all(r[:3] == (1.0, 1.0, 1.0) for r in rows.values())
    other = uav_predict('ratio-ci', str(data), '--models', 'rnn_mdn,rnn_mdn', '--model',
                        folders[0], '--reference-model', folders[1], '--draws', '50')
    assert other.returncode == 0, other.stderr
    rows = _rows(other.stdout)
    assert len(rows) == 6 and any(r[0] != 1.0 for r in rows.values())
