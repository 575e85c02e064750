"""Sizes ``uav-synth`` may be asked for: a count whose dataset cannot fit, more workers than
cores or trajectories, seeds beyond int64. Through the real command where it is about the
command line, through :func:`uav_synth.pipeline.generate` where a budget is set."""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import pytest
from process_tree import command_line, descendants

from uav_common.limits import SEED_MAX, usable_cores
from uav_synth.dataset import ARRAYS_NAME, MANIFEST_NAME
from uav_synth.pipeline import GenerationError, SynthConfig, generate
from uav_synth.pipeline.budget import MEASURE_AFTER, OutputBudget, smallest_trajectory_bytes

CLI = [sys.executable, '-m', 'uav_synth.cli']
TIMEOUT_S = 300


def _run(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *argv], capture_output=True, text=True, timeout=TIMEOUT_S,
                          check=False)


def _one_error_line(result: subprocess.CompletedProcess[str], command: str) -> str:
    assert result.returncode == 2, result.stdout + result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f'uav-synth {command}: error: '), lines
    return lines[0]


def test_a_count_that_cannot_fit_is_refused_before_any_work(tmp_path: Path) -> None:
    # 1e20 trajectories: more bytes than any disk holds, whatever is drawn
    out = tmp_path / 'ds'
    line = _one_error_line(_run('generate', '--count', str(10**20), '--out', str(out),
                                '--workers', '2'), 'generate')
    assert f'count={10**20} does not fit: its dataset needs at least' in line
    assert f'free on {tmp_path}' in line
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize('room', ['disk', 'memory'])
def test_a_run_stops_once_its_accepted_trajectories_say_the_count_will_not_fit(
        tmp_path: Path, room: str) -> None:
    config = SynthConfig()
    count = 10_000
    # room for the smallest trajectories the config allows, not for ones of measured size
    fits_smallest = 2 * count * smallest_trajectory_bytes(config)
    budget = (OutputBudget(disk_bytes=fits_smallest, disk_folder=tmp_path, memory_bytes=None)
              if room == 'disk' else
              OutputBudget(disk_bytes=None, disk_folder=None, memory_bytes=4 * fits_smallest))
    accepted: list[int] = []
    with pytest.raises(GenerationError, match=rf'count={count} does not fit: .* needs about '
                                              r'.*the mean of the first \d+'):
        generate(config, count, seed=0, workers=1, budget=budget, on_accept=accepted.append)
    # refused within the first chunks, not after the count was generated
    assert MEASURE_AFTER <= accepted[-1] < 4 * MEASURE_AFTER


def test_a_count_that_fits_is_generated_with_a_budget(tmp_path: Path) -> None:
    budget = OutputBudget.for_output(tmp_path / 'ds')
    result = generate(SynthConfig(), 3, seed=0, workers=1, budget=budget)
    assert len(result.records) == 3


def _sampled_workers(process: subprocess.Popen[str]) -> int:
    """The most worker processes of ``process`` seen at once while it ran (sampled, so a
    lower bound of the real maximum). The workers are forked: their command line is the
    parent's (multiprocessing's resource tracker, should one run, has its own)."""
    most = 0
    own = command_line(process.pid)
    while process.poll() is None:
        workers = [c for c in descendants(process.pid) if command_line(c[0]) == own]
        most = max(most, len(workers))
        threading.Event().wait(0.005)
    return most


@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='reads /proc')
def test_workers_are_capped_at_the_cores_and_the_count(tmp_path: Path) -> None:
    expected = min(usable_cores(), 3)
    process = subprocess.Popen(
        [*CLI, 'generate', '--count', '3', '--seed', '4', '--workers', '40', '--no-progress',
         '--out', str(tmp_path / 'many')], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)
    most = _sampled_workers(process)
    _, err = process.communicate(timeout=TIMEOUT_S)
    assert process.returncode == 0, err
    assert most <= expected, f'{most} worker processes for 3 trajectories'
    assert f'workers 40 capped at {expected}' in err
    single = _run('generate', '--count', '3', '--seed', '4', '--workers', '1', '--no-progress',
                  '--out', str(tmp_path / 'one'))
    assert single.returncode == 0, single.stderr
    for name in (MANIFEST_NAME, ARRAYS_NAME):
        assert (tmp_path / 'many' / name).read_bytes() == (tmp_path / 'one' / name).read_bytes()


@pytest.mark.parametrize('seed', [SEED_MAX + 1, 2**64, -1])
@pytest.mark.parametrize('command', [
    ['generate', '--count', '2', '--workers', '2'],
    ['flight-report', '--count', '1'],
    ['label-dataset', 'DATASET'],
    ['project-flights', 'LOGS'],
])
def test_a_seed_out_of_range_is_one_error_line(tmp_path: Path, command: list[str],
                                               seed: int) -> None:
    # checked first: the dataset and logs need not even exist
    out = tmp_path / 'out'
    line = _one_error_line(_run(*command, '--seed', str(seed), '--out', str(out)), command[0])
    assert line.endswith(f'--seed={seed} is invalid: must be an integer from 0 to '
                         f'{SEED_MAX} (2**63 - 1)')
    assert not out.exists()


def test_the_largest_seed_generates(tmp_path: Path) -> None:
    out = tmp_path / 'ds'
    result = _run('generate', '--count', '2', '--seed', str(SEED_MAX), '--workers', '2',
                  '--no-progress', '--out', str(out))
    assert result.returncode == 0, result.stderr
    assert f'"seed": {SEED_MAX}' in (out / MANIFEST_NAME).read_text(encoding='utf-8')


def test_a_flight_report_count_that_cannot_fit_the_memory_is_one_error_line(
        tmp_path: Path) -> None:
    out = tmp_path / 'report'
    line = _one_error_line(_run('flight-report', '--count', str(10**20), '--out', str(out)),
                           'flight-report')
    assert line.startswith(f'uav-synth flight-report: error: --count={10**20} does not fit: '
                           'flying it needs about ')
    assert 'per flight at 500 Hz), more than the ' in line
    assert not out.exists()


@pytest.mark.parametrize(('option', 'value'), [('--cameras', str(10**20)), ('--fps', '1e15')])
def test_project_flights_refuses_labels_that_cannot_fit(tmp_path: Path, option: str,
                                                         value: str) -> None:
    log = tmp_path / 'flight.txt'
    log.write_text(''.join(f'{0.05 * i:.2f} {i * 0.1:.2f} 0.0 5.0 0 0 0 1\n'
                           for i in range(100)), encoding='utf-8')
    out = tmp_path / 'labels'
    line = _one_error_line(_run('project-flights', str(log), '--out', str(out), option, value),
                           'project-flights')
    assert 'labelled frames (1 flights x ' in line and ' does not fit: it needs about ' in line
    assert not out.exists()
