"""Tests of ``uav-predict ratios`` on metrics.csv files with the evaluator's columns (run as a
user runs it)."""

from __future__ import annotations

import csv
import re
from pathlib import Path

from uav_predict.metrics import METRIC_COLUMNS


def _write_metrics(folder: Path, fde_mean: dict[tuple[str, str], float]) -> Path:
    """``folder/metrics.csv`` with one row per ``(model, subset)`` and horizon 8, 10, 12."""
    folder.mkdir(parents=True)
    with (folder / 'metrics.csv').open('w', newline='', encoding='utf-8') as handle:
        writer = csv.DictWriter(handle, fieldnames=METRIC_COLUMNS)
        writer.writeheader()
        for (model, subset), fde in fde_mean.items():
            for horizon in (8, 10, 12):
                row = dict.fromkeys(METRIC_COLUMNS, 0.5)
                row.update(model=model, subset=subset, horizon=horizon, windows=40,
                           fde_mean=fde * horizon, fde_median=fde, nll_mean=3.0)
                writer.writerow(row)
    return folder


def test_ratios_of_two_runs(uav_predict, tmp_path: Path) -> None:
    first = _write_metrics(tmp_path / 'run_a', {('rnn_mdn', 'all'): 5.0,
                                                ('kalman_cv', 'all'): 10.0,
                                                ('rnn_mdn', 'clean'): 3.0,
                                                ('kalman_cv', 'clean'): 4.0})
    # no clean rows of the reference: that subset is left out
    second = _write_metrics(tmp_path / 'run_b', {('rnn_mdn', 'all'): 8.0,
                                                 ('kalman_cv', 'all'): 4.0,
                                                 ('rnn_mdn', 'clean'): 1.0})
    result = uav_predict('ratios', str(first), str(second / 'metrics.csv'))
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0].startswith('rnn_mdn / kalman_cv: FDE ratio at 8/10/12 frames'), lines[0]
    rows = re.findall(r'^(\S+)\s+(all|clean)\s+ratio ([0-9.]+)/([0-9.]+)/([0-9.]+) .* n=(\d+)$',
                      result.stdout, flags=re.MULTILINE)
    assert rows == [('run_a', 'all', '0.500', '0.500', '0.500', '40'),
                    ('run_a', 'clean', '0.750', '0.750', '0.750', '40'),
                    ('run_b', 'all', '2.000', '2.000', '2.000', '40')], result.stdout
    swapped = uav_predict('ratios', str(first), '--model', 'kalman_cv', '--reference', 'rnn_mdn')
    assert ' all   ratio 2.000/2.000/2.000 ' in swapped.stdout, swapped.stdout


def test_bad_paths_and_files_give_one_line_errors(uav_predict, one_line, tmp_path: Path) -> None:
    assert 'nowhere' in one_line(uav_predict('ratios', str(tmp_path / 'nowhere')), 'ratios')
    empty = tmp_path / 'empty'
    empty.mkdir()
    assert 'metrics.csv' in one_line(uav_predict('ratios', str(empty)), 'ratios')
    foreign = tmp_path / 'foreign.csv'
    foreign.write_text('a,b\n1,2\n', encoding='utf-8')
    assert 'foreign.csv' in one_line(uav_predict('ratios', str(foreign)), 'ratios')
