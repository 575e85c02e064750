"""Sizes ``uav-predict`` may be asked for: seeds beyond int64 or negative, more ensemble workers
than cores or members. Each through the real command (``python -m uav_predict.cli``)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from test_training import write_synthetic_dataset

from uav_common.limits import SEED_MAX, usable_cores

CLI = [sys.executable, '-m', 'uav_predict.cli']
TIMEOUT_S = 300


def _run(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *argv], capture_output=True, text=True, timeout=TIMEOUT_S,
                          check=False)


@pytest.fixture(scope='module')
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_synthetic_dataset(tmp_path_factory.mktemp('synth') / 'synth')


@pytest.fixture(scope='module')
def annotations(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp('annotations')
    lines = [f'{200 + 3 * t},{250 + (t % 7)},10,6' for t in range(60)]
    (folder / 'seq.txt').write_text('\n'.join(lines) + '\n', encoding='utf-8')
    return folder


def _tiny_config(folder: Path) -> Path:
    path = folder / 'tiny.yaml'
    path.write_text(yaml.safe_dump({
        'model': {'hidden_size': 8, 'embedding_size': 8, 'head_size': 8},
        'train': {'batch_size': 128, 'stride': 8, 'epochs': 1}}))
    return path


@pytest.mark.parametrize('seed', [SEED_MAX + 1, 2**64, -1])
@pytest.mark.parametrize('command', ['evaluate', 'train --seed', 'train --seeds', 'diversity',
                                     'ratio-ci'])
def test_a_seed_out_of_range_is_one_error_line(tmp_path: Path, dataset: Path,
                                               annotations: Path, command: str,
                                               seed: int) -> None:
    out = tmp_path / 'out'
    option = '--seed'
    if command == 'evaluate':
        argv = ['evaluate', '--annotations', str(annotations), '--out', str(out),
                '--models', 'kalman_cv', '--no-progress', '--seed', str(seed)]
    elif command.startswith('train'):
        option = command.split()[1]
        value = str(seed) if option == '--seed' else f'0,{seed}'
        argv = ['train', '--data', str(dataset), '--out', str(out), '--epochs', '1',
                option, value]
    elif command == 'diversity':
        argv = ['diversity', '--data', str(dataset), '--out', str(out), '--seed', str(seed)]
    else:
        argv = ['ratio-ci', str(annotations), '--models', 'kalman_cv,linear', '--seed',
                str(seed)]
    result = _run(*argv)
    assert result.returncode == 2, result.stdout + result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    name = command.split()[0]
    assert lines[0] == (f'uav-predict {name}: error: {option}={seed} is invalid: must be an '
                        f'integer from 0 to {SEED_MAX} (2**63 - 1)')
    assert not out.exists()


@pytest.mark.slow
def test_ensemble_workers_are_capped_at_the_cores_and_the_members(tmp_path: Path,
                                                                   dataset: Path) -> None:
    # The log line says how many run at once (the member pool starts no more than that);
    # the ensemble is the same whatever the worker count.
    expected = min(usable_cores(), 3)
    out = tmp_path / 'ensemble'
    result = _run('train', '--data', str(dataset), '--out', str(out), '--config',
                  str(_tiny_config(tmp_path)), '--seeds', '0,1,2', '--workers', '40')
    assert result.returncode == 0, result.stderr
    assert f'workers 40 capped at {expected}' in result.stderr
    assert yaml.safe_load((out / 'ensemble.yaml').read_text())['members'] == [
        'seed0', 'seed1', 'seed2']


def test_workers_below_one_is_one_error_line(tmp_path: Path, dataset: Path) -> None:
    result = _run('train', '--data', str(dataset), '--out', str(tmp_path / 'out'),
                  '--seeds', '0,1', '--workers', '0')
    assert result.returncode == 2
    assert result.stderr.splitlines() == [
        'uav-predict train: error: --workers=0 is invalid: must be an integer >= 1']


HUGE = 10**20  # beyond int64: numpy can take it neither as a size nor as a step


@pytest.mark.parametrize(('command', 'expected'), [
    ('ratio-ci --draws', 'uav-predict ratio-ci: error: --block must be >= 0 and --draws from 1 '
                         f'to 100000, got 4 and {HUGE}'),
    ('diversity --length', f'uav-predict diversity: error: length={HUGE} is invalid: must be '
                           'an integer from 3 to 1000000'),
])
def test_a_size_beyond_its_range_is_one_error_line(tmp_path: Path, dataset: Path,
                                                   annotations: Path, command: str,
                                                   expected: str) -> None:
    name, option = command.split()
    if name == 'ratio-ci':
        argv = ['ratio-ci', str(annotations), '--models', 'kalman_cv,linear']
    else:
        argv = ['diversity', '--data', str(dataset), '--out', str(tmp_path / 'out')]
    result = _run(*argv, option, str(HUGE))
    assert result.returncode == 2, result.stderr
    assert result.stderr.splitlines() == [expected]


def test_a_stride_beyond_every_track_takes_each_first_window(tmp_path: Path, dataset: Path,
                                                              annotations: Path) -> None:
    # the same windows as a stride of the longest track: one per run of present frames
    evaluated = _run('evaluate', '--annotations', str(annotations), '--out',
                     str(tmp_path / 'ev'), '--models', 'kalman_cv', '--no-progress',
                     '--examples', '1', '--stride', str(HUGE))
    assert evaluated.returncode == 0, evaluated.stderr
    assert 'annotations' in evaluated.stdout and ': 1 windows' in evaluated.stdout
    diversity = _run('diversity', '--data', str(dataset), '--out', str(tmp_path / 'div'),
                     '--prototypes', '2', '--stride', str(HUGE))
    assert diversity.returncode == 0, diversity.stderr
