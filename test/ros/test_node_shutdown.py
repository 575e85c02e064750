"""A node stopped by a signal prints nothing that looks like an error (real node processes).

The failure modes checked: "Failed to publish log message to rosout: publisher's context
is invalid" (a shutdown summary logged after rclpy's signal handler has shut the context
down) and ``[FATAL] Exception in 'timers' callback`` on SIGINT under load (a
KeyboardInterrupt raised inside a callback of the predictor's EventsExecutor). Every process
gets the loopback environment of the ``dds_env`` fixture (test/ros/conftest.py).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from collections.abc import Callable

import pytest

pytestmark = pytest.mark.ros

PYTHON = sys.executable
PROCESS_TIMEOUT_S = 60.0
ERROR_LOOKING = ('Failed to publish', 'FATAL', 'Traceback', 'Error occurred', 'RCLError')


def _start(module: str, env: dict[str, str], *params: str) -> subprocess.Popen[str]:
    argv = [PYTHON, '-m', module, '--ros-args']
    for param in params:
        argv += ['-p', param]
    return subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


def _interrupt(process: subprocess.Popen[str]) -> str:
    process.send_signal(signal.SIGINT)
    try:
        out, _ = process.communicate(timeout=PROCESS_TIMEOUT_S)
    finally:
        if process.poll() is None:
            process.kill()
    return out


def _interrupt_after(process: subprocess.Popen[str], text: str) -> str:
    """SIGINT as soon as ``process`` prints a line holding ``text``; its whole output."""
    assert process.stdout is not None
    seen = []
    for line in process.stdout:
        seen.append(line)
        if text in line:
            break
    return ''.join(seen) + _interrupt(process)


def _assert_clean(process: subprocess.Popen[str], log: str) -> None:
    assert process.returncode == 0, log
    for text in ERROR_LOOKING:
        assert text not in log, log


@pytest.mark.slow
@pytest.mark.parametrize('reliability, depth, flood_s', [('reliable', 50, 2.0),
                                                        ('best_effort', 1, 5.0)])
def test_predictor_stops_cleanly_on_sigint_under_load(ros_context: object,
                                                      dds_env: dict[str, str],
                                                      wait_for: Callable[..., bool],
                                                      reliability: str, depth: int,
                                                      flood_s: float) -> None:
    """SIGINT lands while the EventsExecutor runs callbacks: no FATAL, no failed publish, the
    summary is logged, exit 0.

    A best-effort depth-1 input loses samples all the time. A node that takes the QoS
    ``message_lost`` event deadlocks rmw_fastrtps there (lock-order inversion against its
    receive thread, ros2/rmw_fastrtps#890) and never answers again; this case guards
    against that hang, and the reliable case against a hang after the summary.
    """
    from geometry_msgs.msg import PointStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    predictor = _start('uav_predict.ros.predictor_node', dds_env, 'executor:=events',
                       'publish_markers:=false', 'publish_path:=false',
                       f'reliability:={reliability}', f'depth:={depth}')
    try:
        node = ros_context.node('flood')  # type: ignore[attr-defined]
        policy = (ReliabilityPolicy.RELIABLE if reliability == 'reliable'
                  else ReliabilityPolicy.BEST_EFFORT)
        publisher = node.create_publisher(PointStamped, '/uav/observation',
                                          QoSProfile(depth=50, reliability=policy))
        assert wait_for(lambda: publisher.get_subscription_count() > 0, 60.0, 0.05)
        msg = PointStamped()
        frame = 0

        def publish_for(seconds: float) -> None:
            nonlocal frame
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                frame += 1
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(frame * 40_000_000,
                                                                        1_000_000_000)
                msg.point.x, msg.point.y = 100.0 + 0.5 * frame, 200.0
                publisher.publish(msg)

        publish_for(flood_s)  # not a timing assertion: only builds up load
        predictor.send_signal(signal.SIGINT)
        publish_for(0.5)  # still flooding while it stops
        log, _ = predictor.communicate(timeout=PROCESS_TIMEOUT_S)
    finally:
        if predictor.poll() is None:
            predictor.kill()
            predictor.communicate()
    _assert_clean(predictor, log)
    assert ' observations, ' in log and ' predictions, ' in log, log  # the shutdown summary


def test_fallback_reported_once_and_idle_stop_is_clean(dds_env: dict[str, str]) -> None:
    """use_model:=false: one line says that the Kalman filter predicts (not three); the
    single-threaded executor stops as cleanly as the events one."""
    for executor in ('events', 'single_threaded'):
        predictor = _start('uav_predict.ros.predictor_node', dds_env, 'use_model:=false',
                           f'executor:={executor}')
        log = _interrupt_after(predictor, 'listening on')
        _assert_clean(predictor, log)
        assert log.count('use_model is false') == 1, log
        assert '[predictor]: predicting with kalman_cv only (use_model is false)' in log, log


def test_generator_stops_cleanly_on_sigint(dds_env: dict[str, str]) -> None:
    generator = _start('uav_synth.ros.generator_node', dds_env, 'speedup:=5.0')
    assert generator.stdout is not None
    seen = []
    for line in generator.stdout:
        seen.append(line)
        if 'publishing' in line:
            break
    time.sleep(1.0)  # not a timing assertion: lets it publish a while
    log = ''.join(seen) + _interrupt(generator)
    _assert_clean(generator, log)


def test_sigint_while_the_node_is_being_built_stops_it_cleanly(dds_env: dict[str, str]) -> None:
    """SIGINT as soon as the predictor says which model predicts (inside its constructor,
    before it subscribes): it stops once built, with its summary, nothing error-looking
    (a signal that shut the context down under the constructor would make its last log line
    fail to reach rosout, and no summary would follow)."""
    predictor = _start('uav_predict.ros.predictor_node', dds_env, 'use_model:=false')
    log = _interrupt_after(predictor, 'predicting with')
    _assert_clean(predictor, log)
    assert 'observations,' in log and 'predictions' in log, log  # the shutdown summary


_SIGNAL_IN_A_CALLBACK = """
import os, signal, sys, time
import rclpy
from rclpy.node import Node
from uav_common.ros.node_main import run_node, spin_until_stopped

def make():
    node = Node('signalled')
    def tick():
        os.kill(os.getpid(), signal.SIGTERM if sys.argv[1] == 'term' else signal.SIGINT)
        time.sleep(0.3)  # Python code keeps running after the signal ...
        import xml.dom.minidom  # ... and a first import (scipy, in the generator)
        print('callback finished', flush=True)
        timer.cancel()
    timer = node.create_timer(0.05, tick)
    return node

sys.exit(run_node(make, spin_until_stopped, [], errors=(), report=print))
"""


@pytest.mark.parametrize('which', ['int', 'term'])
def test_a_signal_inside_a_callback_lets_it_finish_and_exits_0(dds_env: dict[str, str],
                                                                which: str) -> None:
    """The node's own callback signals its process, then runs on (a sleep, a first import):
    the callback completes, the loop ends, exit 0. A signal raising a KeyboardInterrupt
    there (rclpy.spin's handlers) would cut the callback short, and a KeyboardInterrupt
    inside an import makes CPython end the process by SIGINT (-2) at exit although main
    returned 0 (a generator stopped during its first tick, which imports scipy)."""
    process = subprocess.run([PYTHON, '-c', _SIGNAL_IN_A_CALLBACK, which], env=dds_env,
                             capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S)
    log = process.stdout + process.stderr
    assert process.returncode == 0, log
    assert 'callback finished' in log, log
    for text in ERROR_LOOKING:
        assert text not in log, log
