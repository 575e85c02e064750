"""The live evaluator refuses an unwritable output_dir before it reads the bag: the real node
on a read-only tmpfs (root ignores permission bits, not a read-only mount; skipped without root
or ``mount``)."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

pytestmark = pytest.mark.ros

PROCESS_TIMEOUT_S = 90.0


@pytest.fixture
def read_only(tmp_path: Path) -> Iterator[Path]:
    if os.geteuid() != 0:
        pytest.skip('mounting a tmpfs needs root')
    folder = tmp_path / 'ro'
    folder.mkdir()
    mounted = subprocess.run(['mount', '-t', 'tmpfs', '-o', 'ro,size=64k', 'tmpfs',
                              str(folder)], capture_output=True, text=True, check=False)
    if mounted.returncode != 0:
        pytest.skip(f'cannot mount a tmpfs: {mounted.stderr.strip()}')
    yield folder
    subprocess.run(['umount', '-l', str(folder)], capture_output=True, check=False)


def test_a_read_only_output_dir_is_refused_before_the_bag(
        read_only: Path, tmp_path: Path, dds_env: dict[str, str]) -> None:
    missing_bag = tmp_path / 'no_such_bag'  # read first, it would be the error
    out = read_only / 'results'
    result = subprocess.run(
        [sys.executable, '-m', 'uav_predict.ros.evaluator_node', '--ros-args',
         '-p', f'bag:={missing_bag}', '-p', f'output_dir:={out}', '-p', 'model:=kalman_cv'],
        cwd=tmp_path, env=dds_env, capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S,
        check=False)
    log = result.stdout + result.stderr
    assert result.returncode == 2, log
    assert 'Traceback' not in log, log
    assert str(out) in log and 'Read-only file system' in log, log
    assert str(missing_bag) not in log, log
    assert os.listdir(read_only) == []
