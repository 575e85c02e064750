"""A stop signal while ``uav-launch`` is still starting its nodes leaves none running.

A signal raised inside ``subprocess.Popen`` after the fork would leave the node being
started running and unknown to the launcher (an orphan that also holds the launcher's
stdout). The launcher holds the signal until the process is recorded, then stops the graph.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Callable
from typing import Any

import pytest

pytestmark = pytest.mark.ros


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_signal_during_start_leaves_no_node_running(
        sig: signal.Signals, private_graph: Any, wait_for: Callable[..., bool]) -> None:
    launcher = subprocess.Popen(
        [sys.executable, '-m', 'launch_scripts.launcher', 'synthetic',
         'predictor.use_model:=false'],
        env=private_graph.env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    helper = private_graph.ros.node('start_stop_probe')
    try:
        assert launcher.stdout is not None
        seen = []
        for line in launcher.stdout:
            seen.append(line)
            if 'starting generator' in line:
                break
        launcher.send_signal(sig)  # while the generator's Popen is (about to be) running
        # an orphan node would keep stdout open: communicate would time out
        rest, _ = launcher.communicate(timeout=60.0)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    log = ''.join(seen) + rest
    assert f'{sig.name}: stopping the graph' in log, log
    assert 'generator exit code' in log, log
    # nodes stopped while importing may exit non-zero; none may stay behind
    assert wait_for(lambda: not {'generator', 'predictor'} & set(helper.get_node_names()),
                    10.0, 0.1)
