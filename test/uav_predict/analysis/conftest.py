"""Fixtures of the analysis tests: running ``uav-predict`` as a user does, a tiny dataset."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

UavPredict = Callable[..., subprocess.CompletedProcess[str]]


@pytest.fixture(scope='session')
def uav_predict(project_root: Path) -> UavPredict:
    """``uav-predict ARGS...`` in a subprocess (text output captured, never raising)."""

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, '-m', 'uav_predict.cli', *args], cwd=project_root,
                              capture_output=True, text=True, check=False, timeout=600)

    return run


def one_line_error(result: subprocess.CompletedProcess[str], command: str) -> str:
    """The single stderr line of a failed ``uav-predict COMMAND`` (rc 2, no traceback)."""
    assert result.returncode == 2, (result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith(f'uav-predict {command}: error: '), result.stderr
    return lines[0]


@pytest.fixture(scope='session')
def one_line() -> Callable[[subprocess.CompletedProcess[str], str], str]:
    """:func:`one_line_error`, as a fixture (test modules here are not importable)."""
    return one_line_error


def write_track(path: Path, centres: np.ndarray) -> Path:
    """An Anti-UAV txt annotation file of 10x10 px boxes around ``centres [F, 2]``."""
    lines = [f'{x - 5:.3f},{y - 5:.3f},10,10' for x, y in centres]
    path.write_text('\n'.join(lines) + '\n', encoding='utf-8')
    return path


@pytest.fixture(name='write_track', scope='session')
def write_track_fixture() -> Callable[[Path, np.ndarray], Path]:
    """:func:`write_track`, as a fixture."""
    return write_track


@pytest.fixture(scope='session')
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """8 trajectories by ``uav-synth generate`` (about 200 evaluation windows)."""
    out = tmp_path_factory.mktemp('synth') / 'ds'
    subprocess.run([sys.executable, '-m', 'uav_synth.cli', 'generate', '--count', '8', '--seed',
                    '0', '--workers', '1', '--no-progress', '--out', str(out)], check=True,
                   capture_output=True, timeout=300)
    return out
