"""Generator worker processes die with ``uav-synth generate`` however it is stopped.

Each test runs the real command with two workers and PD-simulated flights (chunks of several
seconds, so that waiting for a chunk and killing the workers are told apart), checks that the
workers run, stops the parent with a real signal and watches ``/proc`` for the workers.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from process_tree import alive, descendants, kill_all, stop, wait_until

from uav_common.limits import usable_cores

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not sys.platform.startswith('linux'), reason='reads /proc'),
              pytest.mark.skipif(usable_cores() < 2,
                                 reason='two workers need two cores (fewer are not started)')]


def start_generate(tmp_path: Path, project_root: Path) -> tuple[subprocess.Popen[bytes], Path]:
    """``uav-synth generate --workers 2`` in its own session; stderr goes to a file (2,000
    PD-flown trajectories: minutes of work, a dataset that fits)."""
    log = tmp_path / 'stderr.txt'
    with log.open('wb') as handle:
        process = subprocess.Popen(
            [sys.executable, '-m', 'uav_synth.cli', 'generate', '--count', '2000',
             '--seed', '0', '--flight', 'pd', '--out', str(tmp_path / 'ds'), '--workers', '2'],
            cwd=project_root, stdout=subprocess.DEVNULL, stderr=handle, start_new_session=True)
    return process, log


@pytest.mark.parametrize('how', ['SIGKILL', 'SIGTERM', 'SIGINT', 'SIGINT to the group'])
def test_workers_die_with_the_parent(tmp_path: Path, project_root: Path, how: str) -> None:
    process, log = start_generate(tmp_path, project_root)
    workers: set[tuple[int, int]] = set()
    try:
        wait_until(lambda: len(descendants(process.pid)) >= 2, timeout_s=60)
        time.sleep(2.0)  # the workers are well into their chunks
        workers = descendants(process.pid)
        assert len(alive(workers)) >= 2, 'the workers should be running before the signal'
        sent = time.monotonic()
        if how == 'SIGINT to the group':  # a Ctrl-C in the terminal
            os.killpg(process.pid, signal.SIGINT)
        else:
            process.send_signal(getattr(signal, how))
        wait_until(lambda: not alive(workers), timeout_s=10)
        gone_s = time.monotonic() - sent
        process.wait(timeout=10)
    finally:
        kill_all(workers)
        stop(process)
    assert gone_s < 3.0, f'workers lingered {gone_s:.1f} s after {how}'
    if how.startswith('SIGINT'):
        err = log.read_text(errors='replace')
        assert process.returncode == 130, err
        assert 'interrupted' in err and 'Traceback' not in err, err
    else:
        assert process.returncode == -getattr(signal, how)
