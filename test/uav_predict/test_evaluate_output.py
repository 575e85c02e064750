"""Output folders of ``uav-predict`` commands: checked before any work, replaced only whole.

Every test runs the real CLI (``python -m uav_predict.cli``). A nonexistent ``--annotations``
/ ``--data`` proves that the output is checked first: were the input read first, the error
would be about the input.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

CLI = [sys.executable, '-m', 'uav_predict.cli']
TIMEOUT_S = 300


def _run(*argv: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *argv], capture_output=True, text=True, timeout=TIMEOUT_S,
                          cwd=cwd)


def _one_error_line(result: subprocess.CompletedProcess[str], command: str) -> str:
    assert result.returncode == 2, result.stdout + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f'uav-predict {command}: error: '), lines
    assert 'Traceback' not in result.stderr
    return lines[0]


@pytest.fixture(scope='module')
def annotations(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two Anti-UAV txt files (10 x 6 px boxes on smooth curves)."""
    rng = np.random.default_rng(0)
    folder = tmp_path_factory.mktemp('annotations')
    for name, frames in (('seq_a', 120), ('seq_b', 90)):
        t = np.arange(frames, dtype=float)
        uv = np.stack([200 + 3 * t + 20 * np.sin(t / 15), 250 + 10 * np.cos(t / 9)], axis=1)
        uv += rng.normal(scale=0.7, size=uv.shape)
        lines = [f'{u - 5:.2f},{v - 3:.2f},10,6' for u, v in uv]
        (folder / f'{name}.txt').write_text('\n'.join(lines) + '\n', encoding='utf-8')
    return folder


def _evaluate(annotations: Path, out: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    return _run('evaluate', '--annotations', str(annotations), '--out', str(out),
                '--models', 'kalman_cv,last_point', '--no-progress', *extra)


def test_overwrite_replaces_the_whole_evaluation(annotations: Path, tmp_path: Path) -> None:
    out = tmp_path / 'eval'
    first = _evaluate(annotations, out, '--examples', '3')
    assert first.returncode == 0, first.stderr
    assert sorted(p.name for p in (out / 'examples').iterdir()) == [
        'example_00.png', 'example_01.png', 'example_02.png']
    before = (out / 'metrics.csv').read_text(encoding='utf-8')

    # without --overwrite: refused, the earlier output untouched
    refused = _evaluate(annotations, out, '--examples', '1')
    line = _one_error_line(refused, 'evaluate')
    assert str(out) in line and '--overwrite' in line
    assert len(list((out / 'examples').iterdir())) == 3

    # with --overwrite: only the new run's files remain (no stale example from the first)
    second = _evaluate(annotations, out, '--examples', '1', '--overwrite')
    assert second.returncode == 0, second.stderr
    assert sorted(p.name for p in out.iterdir()) == [
        'calibration.csv', 'calibration.png', 'examples', 'metrics.csv', 'metrics.md']
    assert [p.name for p in (out / 'examples').iterdir()] == ['example_00.png']
    assert (out / 'metrics.csv').read_text(encoding='utf-8') == before
    # no hidden temporary folder is left beside it
    assert [p.name for p in tmp_path.iterdir()] == ['eval']

    # --examples 0 --overwrite: examples/ is gone too
    third = _evaluate(annotations, out, '--examples', '0', '--overwrite')
    assert third.returncode == 0, third.stderr
    assert not (out / 'examples').exists()


def test_an_empty_folder_needs_no_overwrite(annotations: Path, tmp_path: Path) -> None:
    out = tmp_path / 'empty'
    out.mkdir()
    result = _evaluate(annotations, out, '--examples', '0')
    assert result.returncode == 0, result.stderr
    assert (out / 'metrics.csv').is_file()


@pytest.mark.parametrize('content', [
    {'notes.txt': 'mine'},  # no metrics.csv: not an evaluation
    {'metrics.csv': 'a,b\n1,2\n'},  # a metrics.csv some other tool wrote
    {'metrics.csv': None, 'notes.txt': 'mine'},  # an evaluation plus a file of the user's
])
def test_overwrite_refuses_a_folder_that_is_not_an_evaluation(
        annotations: Path, tmp_path: Path, content: dict[str, str | None]) -> None:
    out = tmp_path / 'foreign'
    out.mkdir()
    if content.get('metrics.csv', '') is None:
        assert _evaluate(annotations, out, '--examples', '0', '--overwrite').returncode == 0
        content = {k: v for k, v in content.items() if k != 'metrics.csv'}
    for name, text in content.items():
        (out / name).write_text(str(text), encoding='utf-8')
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    line = _one_error_line(_evaluate(tmp_path / 'no_such_input', out, '--overwrite'),
                           'evaluate')
    assert f'refusing to overwrite {out}' in line
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_evaluate_checks_out_before_loading_anything(tmp_path: Path) -> None:
    missing_input = tmp_path / 'no_such_annotations'
    a_file = tmp_path / 'a_file'
    a_file.write_text('keep me', encoding='utf-8')
    line = _one_error_line(_evaluate(missing_input, a_file), 'evaluate')
    assert f'output {a_file} exists and is not a folder' in line
    assert a_file.read_text(encoding='utf-8') == 'keep me'
    line = _one_error_line(_run('evaluate', '--annotations', str(missing_input), '--out', '.',
                                cwd=tmp_path), 'evaluate')
    assert 'the working folder' in line
    # a good --out: now the input is what is wrong
    line = _one_error_line(_evaluate(missing_input, tmp_path / 'new'), 'evaluate')
    assert str(missing_input) in line
    assert not (tmp_path / 'new').exists()


def test_train_and_diversity_check_out_before_loading_data(tmp_path: Path) -> None:
    missing_data = str(tmp_path / 'no_such_dataset')
    a_file = tmp_path / 'a_file'
    a_file.write_text('keep me', encoding='utf-8')
    line = _one_error_line(_run('train', '--data', missing_data, '--out', str(a_file)),
                           'train')
    assert line.endswith(f'--out {a_file} exists and is not a folder'), line
    line = _one_error_line(_run('diversity', '--data', missing_data, '--out',
                                str(a_file / 'sub')), 'diversity')
    assert line.endswith(f'--out {a_file / "sub"} cannot be created: {a_file} is not a '
                         'folder'), line
    assert a_file.read_text(encoding='utf-8') == 'keep me'


def test_train_seeds_error_names_the_option(tmp_path: Path) -> None:
    result = _run('train', '--data', str(tmp_path), '--out', str(tmp_path / 'm'),
                  '--seeds', '0,x')
    assert result.returncode == 2
    last = result.stderr.strip().splitlines()[-1]
    assert last == ("uav-predict train: error: argument --seeds: '0,x' is not a "
                    'comma-separated list of integer seeds (e.g. 0,1,2)'), result.stderr
    assert '_seed_list' not in result.stderr


def test_convert_anti_uav_names_the_overwrite_flag(annotations: Path, tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    first = _run('convert-anti-uav', str(annotations), '--out', str(bag))
    assert first.returncode == 0, first.stderr
    line = _one_error_line(_run('convert-anti-uav', str(annotations), '--out', str(bag)),
                           'convert-anti-uav')
    assert '(pass --overwrite to replace it)' in line, line
