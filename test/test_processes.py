"""uav_common.processes in real processes: the parent-death binding, its race check and fallback.

The prctl path is exercised end to end by test/uav_synth/test_worker_lifetime.py and
test/uav_predict/test_training_signals.py; here a worker is bound to a parent that is already
gone, and the polling fallback of platforms without prctl is forced and checked on Linux.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from process_tree import alive, descendants, kill_all, stop, wait_until

from uav_common.processes import kill_processes

pytestmark = pytest.mark.skipif(not sys.platform.startswith('linux'), reason='reads /proc')

NOT_A_PID = 2**22 + 1  # above Linux's largest pid_max: nobody's parent


def test_worker_whose_parent_is_already_gone_exits_at_once(project_root: Path) -> None:
    code = ('from uav_common.processes import bind_to_parent\n'
            f'bind_to_parent({NOT_A_PID})\n'
            'print("still running")\n')
    done = subprocess.run([sys.executable, '-c', code], cwd=project_root, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 1 and 'still running' not in done.stdout, done.stderr


def test_polling_fallback_ends_an_orphan(project_root: Path) -> None:
    # A middle process starts a worker bound with prctl disabled, then is SIGKILLed.
    worker = textwrap.dedent("""
        import os, sys, time
        import uav_common.processes as processes
        processes._set_parent_death_signal = lambda number: False  # as without prctl
        processes.PARENT_POLL_S = 0.05
        processes.bind_to_parent(os.getppid())
        print('bound', flush=True)
        time.sleep(60)
    """)
    middle = ('import subprocess, sys, time\n'
              f'subprocess.Popen([sys.executable, "-c", {worker!r}])\n'
              'time.sleep(60)\n')
    process = subprocess.Popen([sys.executable, '-c', middle], cwd=project_root,
                               stdout=subprocess.PIPE, text=True)
    children: set[tuple[int, int]] = set()
    try:
        assert process.stdout is not None
        assert process.stdout.readline().strip() == 'bound'
        children = descendants(process.pid)
        assert len(children) == 1
        process.send_signal(signal.SIGKILL)
        assert wait_until(lambda: not alive(children), timeout_s=5) < 2.0
    finally:
        kill_all(children)
        stop(process)


def test_kill_processes_skips_processes_never_started_or_gone() -> None:
    import multiprocessing

    context = multiprocessing.get_context('spawn')
    never = context.Process(target=print)
    finished = context.Process(target=print, args=('',))
    finished.start()
    finished.join()
    assert kill_processes([never, finished]) == []
