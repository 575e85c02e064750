"""`--overwrite` replaces only the tool's own output, probed the way a user would.

Every command runs as a real subprocess (``python -m uav_synth.cli`` / ``uav_predict.cli``) in
its own working folder, so ``--out .`` and parents of the working folder are the real thing.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from uav_common.files import atomic_directory, remove_stale_partials
from uav_common.output_checks import OutputError
from uav_synth.dataset import DATASET_OUTPUT, load_dataset, write_dataset


def _run(cwd: Path, module: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, '-m', module, *args], cwd=cwd, capture_output=True,
                          text=True, timeout=300, check=False)


def _synth(cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return _run(cwd, 'uav_synth.cli', *args)


def _generate(cwd: Path, out: str, *extra: str) -> subprocess.CompletedProcess[str]:
    return _synth(cwd, 'generate', '--count', '3', '--seed', '1', '--workers', '1',
                  '--no-progress', '--out', out, *extra)


def _one_line_error(result: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert 'Traceback' not in result.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


def _hidden(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith('.'))


def test_overwrite_refuses_a_regular_file(tmp_path: Path) -> None:
    (tmp_path / 'notes.txt').write_text('mine')
    result = _generate(tmp_path, 'notes.txt', '--overwrite')
    _one_line_error(result, 'notes.txt', 'not a folder')
    assert (tmp_path / 'notes.txt').read_text() == 'mine'


def test_overwrite_refuses_a_folder_the_tool_did_not_write(tmp_path: Path) -> None:
    thesis = tmp_path / 'work' / 'thesis.tex'
    thesis.parent.mkdir()
    thesis.write_text('\\chapter{Results}')
    result = _generate(tmp_path, 'work', '--overwrite')
    _one_line_error(result, 'work', 'manifest.json')
    assert thesis.read_text() == '\\chapter{Results}'


def test_overwrite_refuses_a_dataset_with_a_users_file_in_it(tmp_path: Path) -> None:
    assert _generate(tmp_path, 'ds').returncode == 0
    (tmp_path / 'ds' / 'thesis.tex').write_text('x')
    result = _generate(tmp_path, 'ds', '--overwrite')
    _one_line_error(result, "'thesis.tex'")
    assert (tmp_path / 'ds' / 'thesis.tex').read_text() == 'x'
    assert len(load_dataset(tmp_path / 'ds')) == 3


@pytest.mark.parametrize('out', ['.', '..', './'])
def test_the_working_folder_and_its_parents_are_refused(tmp_path: Path, out: str) -> None:
    cwd = tmp_path / 'here'
    cwd.mkdir()
    (cwd / 'keep.txt').write_text('k')
    result = _generate(cwd, out, '--overwrite')
    _one_line_error(result, 'working folder')
    assert (cwd / 'keep.txt').read_text() == 'k'
    assert _hidden(cwd) == [] and _hidden(tmp_path) == []


def _generate_in_deleted_folder(folder: Path, out: str) -> subprocess.CompletedProcess[str]:
    """``generate`` started in ``folder`` after it was deleted (as when a worktree is removed
    under a running command: the output is then placed once the work is done)."""
    folder.mkdir()
    script = 'cd "$1" && rmdir "$1" && shift && exec "$@"'
    return subprocess.run(
        ['sh', '-c', script, 'sh', str(folder), sys.executable, '-m', 'uav_synth.cli',
         'generate', '--count', '3', '--seed', '1', '--workers', '1', '--no-progress',
         '--out', out], capture_output=True, text=True, timeout=300, check=False)


def test_a_deleted_working_folder_is_a_one_line_error_or_no_matter(tmp_path: Path) -> None:
    _one_line_error(_generate_in_deleted_folder(tmp_path / 'gone', 'ds'),
                    'ds', 'working folder no longer exists')
    absolute = tmp_path / 'kept'
    result = _generate_in_deleted_folder(tmp_path / 'gone_too', str(absolute))
    assert result.returncode == 0, result.stderr
    assert len(load_dataset(absolute)) == 3


def test_overwrite_replaces_its_own_dataset_and_leaves_nothing_behind(tmp_path: Path) -> None:
    assert _generate(tmp_path, 'ds').returncode == 0
    refused = _generate(tmp_path, 'ds')
    _one_line_error(refused, 'already exists', '--overwrite')
    result = _synth(tmp_path, 'generate', '--count', '4', '--seed', '2', '--workers', '1',
                    '--no-progress', '--out', 'ds', '--overwrite')
    assert result.returncode == 0, result.stderr
    assert len(load_dataset(tmp_path / 'ds')) == 4
    assert _hidden(tmp_path) == []


def test_an_empty_folder_is_used_without_overwrite(tmp_path: Path) -> None:
    (tmp_path / 'ds').mkdir()
    assert _generate(tmp_path, 'ds').returncode == 0
    assert len(load_dataset(tmp_path / 'ds')) == 3


def test_count_zero_is_refused_before_writing(tmp_path: Path) -> None:
    result = _synth(tmp_path, 'generate', '--count', '0', '--out', 'ds', '--no-progress')
    _one_line_error(result, '--count')
    assert not (tmp_path / 'ds').exists()


def test_export_bag_refuses_an_empty_dataset_and_a_non_bag(tmp_path: Path) -> None:
    write_dataset(tmp_path / 'empty', [], {})
    result = _synth(tmp_path, 'export-bag', 'empty', '--out', 'bag')
    _one_line_error(result, 'no trajectory')
    assert not (tmp_path / 'bag').exists()
    assert _generate(tmp_path, 'ds').returncode == 0
    result = _synth(tmp_path, 'export-bag', 'ds', '--out', 'ds', '--overwrite')
    _one_line_error(result, 'metadata.yaml')
    assert len(load_dataset(tmp_path / 'ds')) == 3
    assert _synth(tmp_path, 'export-bag', 'ds', '--out', 'bag').returncode == 0
    again = _synth(tmp_path, 'export-bag', 'ds', '--out', 'bag', '--overwrite')
    assert again.returncode == 0, again.stderr
    assert 'observations' in again.stdout and 'frames' in again.stdout
    assert _hidden(tmp_path) == []


def test_flight_report_refuses_a_users_folder(tmp_path: Path) -> None:
    (tmp_path / 'report').mkdir()
    (tmp_path / 'report' / 'thesis.tex').write_text('x')
    result = _synth(tmp_path, 'flight-report', '--count', '1', '--out', 'report', '--overwrite')
    _one_line_error(result, 'tracking_error.csv')
    assert (tmp_path / 'report' / 'thesis.tex').read_text() == 'x'


def _txt(path: Path, frames: int = 12) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(''.join(f'{100 + 2 * i},{200 + i},10,8\n' for i in range(frames)))
    return path


def test_per_sequence_bags_get_distinct_safe_names(tmp_path: Path) -> None:
    _txt(tmp_path / 'src' / 'a' / 'seq.txt')
    _txt(tmp_path / 'src' / 'b' / 'seq.txt', frames=15)
    _txt(tmp_path / 'src' / 'c' / '..txt')
    (tmp_path / 'bags').mkdir()
    (tmp_path / 'bags' / 'README.md').write_text('mine')
    # a folder skips hidden files, so ..txt (sequence name '.') is given by name
    sources = ('src', 'src/c/..txt')
    result = _run(tmp_path, 'uav_predict.cli', 'convert-anti-uav', *sources, '--per-sequence',
                  '--out', 'bags', '--overwrite')
    assert result.returncode == 0, result.stderr
    names = sorted(p.name for p in (tmp_path / 'bags').iterdir())
    assert names == ['README.md', 'seq', 'seq_2', 'sequence'], names
    assert (tmp_path / 'bags' / 'README.md').read_text() == 'mine'
    for bag in ('seq', 'seq_2', 'sequence'):
        assert (tmp_path / 'bags' / bag / 'metadata.yaml').is_file()
    # a second run with --overwrite replaces exactly its own bags
    again = _run(tmp_path, 'uav_predict.cli', 'convert-anti-uav', *sources, '--per-sequence',
                 '--out', 'bags', '--overwrite')
    assert again.returncode == 0, again.stderr
    assert sorted(p.name for p in (tmp_path / 'bags').iterdir()) == names
    assert _hidden(tmp_path / 'bags') == []


def test_convert_refuses_to_overwrite_a_non_bag_before_reading(tmp_path: Path) -> None:
    _txt(tmp_path / 'seq.txt')
    (tmp_path / 'out').mkdir()
    (tmp_path / 'out' / 'data.csv').write_text('x')
    result = _run(tmp_path, 'uav_predict.cli', 'convert-anti-uav', 'seq.txt', '--out', 'out',
                  '--overwrite')
    _one_line_error(result, 'metadata.yaml')
    assert (tmp_path / 'out' / 'data.csv').read_text() == 'x'
    refused = _run(tmp_path, 'uav_predict.cli', 'convert-anti-uav', 'seq.txt', '--out', 'out')
    _one_line_error(refused, '--overwrite')


def test_stale_partials_of_dead_processes_are_removed(tmp_path: Path) -> None:
    dead = subprocess.run([sys.executable, '-c', 'import os; print(os.getpid())'],
                          capture_output=True, text=True, check=True)
    dead_pid = int(dead.stdout)
    stale = tmp_path / f'.ds.{dead_pid}.abc.partial'
    live = tmp_path / f'.ds.{os.getppid()}.def.partial'
    foreign = tmp_path / '.ds.notapid.partial'
    for folder in (stale, live, foreign):
        folder.mkdir()
    assert remove_stale_partials(tmp_path, 'ds') == [stale]
    assert not stale.exists() and live.exists() and foreign.exists()
    stale.mkdir()
    with atomic_directory(tmp_path / 'ds', DATASET_OUTPUT) as tmp:
        (tmp / 'manifest.json').write_text('{}')
    assert not stale.exists()


def test_a_failed_write_keeps_the_previous_output(tmp_path: Path) -> None:
    write_dataset(tmp_path / 'ds', [], {'a': 1})
    before = (tmp_path / 'ds' / 'manifest.json').read_bytes()
    with pytest.raises(RuntimeError), \
            atomic_directory(tmp_path / 'ds', DATASET_OUTPUT, overwrite=True) as tmp:
        (tmp / 'manifest.json').write_text('half')
        raise RuntimeError('interrupted')
    assert (tmp_path / 'ds' / 'manifest.json').read_bytes() == before
    assert _hidden(tmp_path) == []


def test_a_folder_changed_during_the_run_is_not_replaced(tmp_path: Path) -> None:
    write_dataset(tmp_path / 'ds', [], {})
    with pytest.raises(OutputError, match=r'thesis\.tex'), \
            atomic_directory(tmp_path / 'ds', DATASET_OUTPUT, overwrite=True) as tmp:
        (tmp / 'manifest.json').write_text('{}')
        (tmp_path / 'ds' / 'thesis.tex').write_text('written meanwhile')
    assert (tmp_path / 'ds' / 'thesis.tex').read_text() == 'written meanwhile'
    assert _hidden(tmp_path) == []


def test_a_symbolic_link_is_not_replaced(tmp_path: Path) -> None:
    assert _generate(tmp_path, 'ds').returncode == 0
    (tmp_path / 'link').symlink_to(tmp_path / 'ds')
    result = _generate(tmp_path, 'link', '--overwrite')
    _one_line_error(result, 'symbolic link')
    assert (tmp_path / 'link').is_symlink() and len(load_dataset(tmp_path / 'ds')) == 3
