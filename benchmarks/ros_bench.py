"""What the two forms of ``bench_ros_latency.py`` share: the loopback DDS environment (set
before rclpy loads), the QoS, spinning, the measurement loop of a driver (publish at a rate,
collect the answers' latencies) and the predictor or echo process it runs against.

Not a benchmark of its own: ``bench_ros_latency.py`` and :mod:`ros_multi_target` import it
(scripts in this folder import their siblings by name, as Python puts a script's folder first
on ``sys.path``).
"""

from __future__ import annotations

import os
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import Protocol

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

# The loopback DDS environment must be in place before rclpy loads the middleware.
from uav_common.dds_env import apply_loopback_dds_env

# The echo child runs bench_ros_latency.py too: it must join its parent's domain, not draw a
# new one.
_PARENT_DOMAIN = os.environ.get('UAV_TRAJ_BENCH_DOMAIN')
ENV = apply_loopback_dds_env(int(_PARENT_DOMAIN) if _PARENT_DOMAIN else None)
ENV['UAV_TRAJ_BENCH_DOMAIN'] = ENV['ROS_DOMAIN_ID']

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from rclpy.experimental import EventsExecutor  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402

#: The benchmark script both forms run (the echo children run it too).
SCRIPT = Path(__file__).with_name('bench_ros_latency.py')
QOS = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
FRAME_RATE_HZ = 30.0



class DriverLike(Protocol):
    """What :func:`run` drives: publishers of inputs and subscriptions of answers on ``node``,
    a frame timer callback, and the latencies of the answers so far (under ``lock``)."""

    node: rclpy.node.Node
    lock: threading.Lock
    pubs: list
    subs: list
    latency_ns: list[int]
    received: int
    frames_left: int

    def connected(self) -> bool: ...

    def publish_frame(self) -> None: ...

    def reset(self) -> None: ...

def spin_until_shutdown(node: rclpy.node.Node) -> None:
    """Spin ``node`` on an events executor until Ctrl-C or shutdown, then destroy it."""
    executor = EventsExecutor()
    executor.add_node(node)
    try:
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def loadavg() -> list[float]:
    """1, 5 and 15 min load average (2 shared cores: other work runs too)."""
    return [round(x, 2) for x in os.getloadavg()]


def spin_for(executor, seconds: float, until=None) -> None:
    """Spin ``executor`` in this thread for ``seconds`` (or until ``until()`` holds)."""
    deadline = time.perf_counter() + seconds
    while time.perf_counter() < deadline and not (until is not None and until()):
        executor.spin_once(timeout_sec=0.005)


def run(driver: DriverLike, executor, rate_hz: float, duration_s: float,
        warmup_s: float = 1.0) -> dict[str, float]:
    """Publish at ``rate_hz`` frames/s for ``duration_s`` after a warm-up; latency figures.

    Publishing is a timer of the driver node and everything runs in this one thread, so
    the events executor can be used (it keeps the GIL while it waits).
    """
    timer = driver.node.create_timer(1.0 / rate_hz, driver.publish_frame)
    spin_for(executor, warmup_s)
    timer.cancel()
    spin_for(executor, 0.2)
    driver.reset()
    frames = int(duration_s * rate_hz)
    driver.frames_left = frames
    timer.reset()
    spin_for(executor, duration_s + 5.0, until=lambda: driver.frames_left <= 0)
    timer.cancel()
    driver.node.destroy_timer(timer)
    sent = frames * len(driver.pubs)
    spin_for(executor, 1.0, until=lambda: driver.received >= sent)
    with driver.lock:
        lat = np.array(driver.latency_ns, dtype=float) / 1e6
        received = driver.received
    if lat.size == 0:
        return {'sent': sent, 'received': 0, 'p50_ms': float('nan'), 'p99_ms': float('nan'),
                'max_ms': float('nan'), 'drift_ms': float('nan')}
    half = lat.size // 2
    drift = float(np.median(lat[half:]) - np.median(lat[:half])) if half else 0.0
    return {'sent': sent, 'received': received, 'p50_ms': float(np.percentile(lat, 50)),
            'p99_ms': float(np.percentile(lat, 99)), 'max_ms': float(lat.max()),
            'drift_ms': drift}


def start_process(argv: list[str]) -> subprocess.Popen:
    log = tempfile.TemporaryFile(mode='w+')  # noqa: SIM115 - lives as long as the process
    process = subprocess.Popen(argv, env=ENV, stdout=log, stderr=subprocess.STDOUT, text=True)
    process.log = log  # type: ignore[attr-defined]
    return process


def stop_process(process: subprocess.Popen) -> None:
    process.send_signal(2)
    try:
        process.wait(timeout=10)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def wait_connected(driver: DriverLike, executor, process: subprocess.Popen,
                   timeout_s: float = 60.0) -> None:
    deadline = time.perf_counter() + timeout_s
    while not driver.connected():
        executor.spin_once(timeout_sec=0.01)
        if process.poll() is not None or time.perf_counter() > deadline:
            process.log.seek(0)  # type: ignore[attr-defined]
            output = process.log.read()  # type: ignore[attr-defined]
            msg = f'node did not come up (exit {process.poll()}):\n{output}'
            raise RuntimeError(msg)
        time.sleep(0.05)


def model_params(model_dir: Path | None, kalman_only: bool = False) -> list[str]:
    """Predictor ``--ros-args`` for the model: none = the shipped default model."""
    if kalman_only:
        return ['-p', 'use_model:=false']
    return [] if model_dir is None else ['-p', f'model_dir:={model_dir}']


def release(node, driver, process: subprocess.Popen) -> None:
    """Stop ``process`` and destroy the driver's publishers and subscriptions on ``node``."""
    stop_process(process)
    for entity in driver.pubs:
        node.destroy_publisher(entity)
    for entity in driver.subs:
        node.destroy_subscription(entity)


def process_log_tail(process: subprocess.Popen, lines: int = 15) -> list[str]:
    process.log.seek(0)  # type: ignore[attr-defined]
    return process.log.read().splitlines()[-lines:]  # type: ignore[attr-defined]
