"""Outputs that cannot be written: a full disk, a read-only folder, an over-long name, a closed
stdout, a run killed half-way.

Every command runs as a real subprocess (``python -m uav_synth.cli`` / ``uav_predict.cli``)
on a real file system: a small tmpfs mounted under ``tmp_path`` (full: a filler file takes its
space; read-only: mounted ``ro``), so these tests need root and ``mount`` and are skipped
without them. The contract: one line on stderr naming what was wrong, exit code 2, nothing
left under the output's name, no temporaries, and nothing that was there before touched.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from uav_common.output_checks import OutputError
from uav_synth.dataset import load_dataset

SYNTH = 'uav_synth.cli'
PREDICT = 'uav_predict.cli'


def _run(cwd: Path, module: str, *args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, '-m', module, *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=600, check=False)


def _one_line_error(result: subprocess.CompletedProcess[str], *needles: str,
                    after_work: bool = False) -> str:
    """The error line; with ``after_work``, progress bars may precede it on stderr."""
    assert result.returncode == 2, result.stderr
    assert 'Traceback' not in result.stderr, result.stderr
    lines = result.stderr.strip().splitlines()
    if after_work:
        lines = [line for line in lines if line.startswith(('uav-synth ', 'uav-predict '))]
    assert len(lines) == 1, result.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def _mount_tmpfs(target: Path, options: str) -> None:
    if os.geteuid() != 0:
        pytest.skip('mounting a tmpfs needs root')
    target.mkdir()
    result = subprocess.run(['mount', '-t', 'tmpfs', '-o', options, 'tmpfs', str(target)],
                            capture_output=True, text=True, check=False)
    if result.returncode != 0:
        pytest.skip(f'cannot mount a tmpfs: {result.stderr.strip()}')


def _unmount(target: Path) -> None:
    subprocess.run(['umount', '-l', str(target)], capture_output=True, check=False)


def _fill(disk: Path, free: int = 0) -> int:
    """Fill ``disk`` with ``disk/filler`` but ``free`` bytes; the filler's size."""
    fd = os.open(disk / 'filler', os.O_WRONLY | os.O_CREAT)
    size = 0
    try:
        while True:
            size += os.write(fd, b'x' * 4096)
    except OSError:
        pass
    finally:
        os.close(fd)
    os.truncate(disk / 'filler', size - free)
    return size - free


@contextmanager
def _tmpfs(folder: Path, options: str) -> Iterator[Path]:
    _mount_tmpfs(folder, options)
    try:
        yield folder
    finally:
        _unmount(folder)


@pytest.fixture
def disk(tmp_path: Path) -> Iterator[Path]:
    """An empty 256 KiB tmpfs."""
    with _tmpfs(tmp_path / 'disk', 'size=256k') as folder:
        yield folder


@pytest.fixture
def read_only(tmp_path: Path) -> Iterator[Path]:
    """A read-only tmpfs (root ignores permission bits, not a read-only mount)."""
    with _tmpfs(tmp_path / 'ro', 'ro,size=64k') as folder:
        yield folder


@pytest.fixture(scope='module')
def inputs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small dataset (``ds``), annotations (``ann``: 20 sequences) and a flight log
    (``logs``)."""
    folder = tmp_path_factory.mktemp('inputs')
    made = _run(folder, SYNTH, 'generate', '--count', '3', '--seed', '1', '--workers', '1',
                '--no-progress', '--out', 'ds')
    assert made.returncode == 0, made.stderr
    (folder / 'ann').mkdir()
    for k in range(20):
        (folder / 'ann' / f's{k:02d}.txt').write_text(
            ''.join(f'{100 + 2 * i},{200 + i},10,8\n' for i in range(40)))
    (folder / 'logs').mkdir()
    lines = [f'{i / 100:.3f} {3 * math.cos(i / 100):.4f} {3 * math.sin(i / 100):.4f} '
             f'{1 + i / 1000:.4f} 0 0 0 1' for i in range(1000)]
    (folder / 'logs' / 'circle.txt').write_text('\n'.join(lines) + '\n')
    return folder


#: Every command with an output: (name, module, arguments); ``OUT`` is the output path.
COMMANDS = [
    ('generate', SYNTH, ('generate', '--count', '3', '--seed', '1', '--workers', '1',
                         '--no-progress', '--out', 'OUT')),
    ('export-bag', SYNTH, ('export-bag', 'ds', '--out', 'OUT')),
    ('plot', SYNTH, ('plot', 'ds', '--out', 'OUT')),
    ('label-dataset', SYNTH, ('label-dataset', 'ds', '--sensor', 'eo', '--out', 'OUT')),
    ('project-flights', SYNTH, ('project-flights', 'logs', '--out', 'OUT')),
    ('convert-anti-uav', PREDICT, ('convert-anti-uav', 'ann', '--out', 'OUT')),
    ('convert-anti-uav --per-sequence', PREDICT,
     ('convert-anti-uav', 'ann', '--per-sequence', '--out', 'OUT')),
    ('evaluate', PREDICT, ('evaluate', '--annotations', 'ann', '--out', 'OUT', '--models',
                           'linear,last_point', '--examples', '1', '--no-progress')),
    ('flight-report', SYNTH, ('flight-report', '--count', '1', '--rate-hz', '50',
                              '--out', 'OUT')),
]
#: Commands run on a read-only folder only (training takes long; diversity and persistence
#: write their files one by one, not as one output).
READ_ONLY_COMMANDS = [
    ('train', PREDICT, ('train', '--data', 'ds', '--epochs', '1', '--out', 'OUT')),
    ('diversity', PREDICT, ('diversity', '--data', 'ds', '--out', 'OUT')),
    ('persistence --plot', PREDICT, ('persistence', 'ann', '--plot', 'OUT')),
]


def _with_out(args: tuple[str, ...], out: Path) -> list[str]:
    return [str(out) if word == 'OUT' else word for word in args]


@pytest.mark.parametrize(('name', 'module', 'args'), COMMANDS, ids=[c[0] for c in COMMANDS])
def test_a_full_disk_is_one_line_and_leaves_nothing(disk: Path, inputs: Path, name: str,
                                                    module: str, args: tuple[str, ...]) -> None:
    size = _fill(disk)
    result = _run(inputs, module, *_with_out(args, disk / 'out'))
    line = _one_line_error(result, str(disk), after_work=True)
    # (generate may refuse before the work: its estimate of the space it needs does not fit)
    assert (str(disk / 'out') in line and 'No space left on device' in line) \
        or 'free on' in line, line
    assert sorted(os.listdir(disk)) == ['filler']  # no output, no empty folder, no temporary
    assert (disk / 'filler').stat().st_size == size


@pytest.mark.parametrize('existing', [False, True], ids=['new folder', 'existing folder'])
def test_per_sequence_bags_that_fill_the_disk_half_way_leave_none(
        disk: Path, inputs: Path, existing: bool) -> None:
    _fill(disk, free=96 * 1024)  # room for a few of the 20 bags
    out = disk / 'bags'
    if existing:
        out.mkdir()
        (out / 'README.md').write_text('mine')
    result = _run(inputs, PREDICT, 'convert-anti-uav', 'ann', '--per-sequence', '--out', out)
    _one_line_error(result, str(out), 'No space left on device', after_work=True)
    assert sorted(os.listdir(disk)) == (['bags', 'filler'] if existing else ['filler'])
    if existing:
        assert os.listdir(out) == ['README.md'] and (out / 'README.md').read_text() == 'mine'


def _complete_bags(root: Path) -> int:
    """Bags with their metadata written, in ``root/<folder>/`` (hidden folders too); 0 while
    the converter renames a folder under the glob (its partial folder becomes the output)."""
    try:
        return len(list(root.glob('*/*/metadata.yaml')))
    except FileNotFoundError:
        return 0


@pytest.mark.slow
@pytest.mark.parametrize('existing', [False, True], ids=['new folder', 'existing folder'])
def test_per_sequence_bags_killed_half_way_leave_no_bag(tmp_path: Path, existing: bool) -> None:
    (tmp_path / 'ann').mkdir()
    for k in range(300):
        (tmp_path / 'ann' / f's{k:03d}.txt').write_text(
            ''.join(f'{100 + i},{200 + i},10,8\n' for i in range(30)))
    out = tmp_path / 'bags'
    if existing:
        out.mkdir()
        (out / 'README.md').write_text('mine')
    command = [sys.executable, '-m', PREDICT, 'convert-anti-uav', 'ann', '--per-sequence',
               '--out', 'bags']
    process = subprocess.Popen(command, cwd=tmp_path, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    try:
        while _complete_bags(tmp_path) + _complete_bags(out) < 5:
            assert process.poll() is None, 'the conversion ended before it could be killed'
            time.sleep(0.01)
        process.send_signal(signal.SIGKILL)
    finally:
        process.kill()
        process.wait()
    if existing:
        assert sorted(p.name for p in out.iterdir() if not p.name.startswith('.')) == \
            ['README.md']
    else:
        assert not out.exists()
    again = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=600,
                           check=False)
    assert again.returncode == 0, again.stderr
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted([f's{k:03d}' for k in range(300)] + (['README.md'] if existing
                                                                else []))
    hidden = [p.name for p in tmp_path.iterdir() if p.name.startswith('.')]
    assert hidden == []  # the killed run's partial folder is gone too


@pytest.mark.parametrize(('name', 'module', 'args'), COMMANDS + READ_ONLY_COMMANDS,
                         ids=[c[0] for c in COMMANDS + READ_ONLY_COMMANDS])
def test_a_read_only_folder_is_refused_before_the_work(read_only: Path, inputs: Path,
                                                       name: str, module: str,
                                                       args: tuple[str, ...]) -> None:
    out = read_only / 'out.png' if name.startswith('persistence') else read_only / 'out'
    # with progress bars: work before the refusal would show on stderr (more than one line)
    args = tuple(word for word in args if word != '--no-progress')
    result = _run(inputs, module, *_with_out(args, out))
    line = _one_line_error(result, 'Read-only file system')
    assert str(read_only) in line
    assert os.listdir(read_only) == []


def test_plot_refuses_a_read_only_folder_before_reading_the_dataset(read_only: Path,
                                                                   tmp_path: Path) -> None:
    result = _run(tmp_path, SYNTH, 'plot', 'no_such_dataset', '--out', read_only / 'plots')
    _one_line_error(result, str(read_only), 'Read-only file system')


def test_the_evaluators_output_check_finds_a_read_only_folder(read_only: Path) -> None:
    from uav_predict.evaluation import check_evaluation_output  # the live evaluator's check

    with pytest.raises(OutputError, match='Read-only file system'):
        check_evaluation_output(read_only / 'evaluation', overwrite=False)


def test_a_name_over_255_bytes_is_one_line(tmp_path: Path) -> None:
    result = _run(tmp_path, SYNTH, 'generate', '--count', '3', '--seed', '1', '--workers', '1',
                  '--no-progress', '--out', 'x' * 300)
    _one_line_error(result, '300 bytes')
    assert os.listdir(tmp_path) == []


def test_a_long_name_that_fits_is_written(tmp_path: Path) -> None:
    name = 'd' * 250  # a valid name, though its temporary folder's would not be
    result = _run(tmp_path, SYNTH, 'generate', '--count', '3', '--seed', '1', '--workers', '1',
                  '--no-progress', '--out', name)
    assert result.returncode == 0, result.stderr
    assert os.listdir(tmp_path) == [name] and len(load_dataset(tmp_path / name)) == 3


def test_a_closed_stdout_ends_quietly_with_the_output_complete(tmp_path: Path) -> None:
    read, write = os.pipe()
    os.close(read)  # as `| head -1` does once it has its line
    try:
        result = subprocess.run(
            [sys.executable, '-m', SYNTH, 'generate', '--count', '3', '--seed', '1',
             '--workers', '1', '--no-progress', '--out', 'ds'],
            cwd=tmp_path, stdout=write, stderr=subprocess.PIPE, text=True, timeout=600,
            check=False)
    finally:
        os.close(write)
    assert result.stderr == ''
    assert result.returncode == 1
    assert os.listdir(tmp_path) == ['ds'] and len(load_dataset(tmp_path / 'ds')) == 3
