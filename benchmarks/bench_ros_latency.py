"""Observation-to-prediction latency of the predictor node through loopback DDS.

A driver node publishes one PointStamped per track per camera frame (all tracks of a frame at
once, like one camera seeing several targets) on ``/bench/uav<i>/observation`` and timestamps
the matching ``.../prediction`` PointCloud2 when it arrives. The predictor runs in its own
process (``python -m uav_predict.ros.predictor_node``) with an untrained LSTM-MDN of the
default size (same compute as a trained one; ``--model-dir`` to use another) so short tracks
use the Kalman filter and long ones the network. Measured in the same run:

1. the bare DDS round trip of a PointStamped through an echo node in another process
   (baseline: two DDS hops and two rclpy callbacks, no prediction);
2. latency p50/p99 for 1, 10 and 100 concurrent tracks at 30 Hz, with only the PointCloud2
   (what the evaluator consumes) and with RViz markers + path as well;
3. the highest sustained total observation rate: 10 tracks at a rising frame rate until
   predictions go missing or latency keeps growing.

Target: p99 < 5 ms at 100 tracks x 30 Hz. Runs for about a minute; ``--duration`` shortens it.

    .venv/bin/python benchmarks/bench_ros_latency.py [--duration 3] [--model-dir DIR]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from functools import partial
from pathlib import Path

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

# The loopback DDS environment must be in place before rclpy loads the middleware.
from uav_predict.ros.dds_env import apply_loopback_dds_env

# The echo child runs this file too: it must join its parent's domain, not draw a new one.
_PARENT_DOMAIN = os.environ.get('UAV_TRAJ_BENCH_DOMAIN')
ENV = apply_loopback_dds_env(int(_PARENT_DOMAIN) if _PARENT_DOMAIN else None)
ENV['UAV_TRAJ_BENCH_DOMAIN'] = ENV['ROS_DOMAIN_ID']

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from geometry_msgs.msg import PointStamped  # noqa: E402
from rclpy.experimental import EventsExecutor  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import PointCloud2  # noqa: E402
from tqdm import tqdm  # noqa: E402

from uav_predict.ros.conversions import observation_to_msg, stamp_to_ns  # noqa: E402

QOS = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
FRAME_RATE_HZ = 30.0


def echo_main(topics: int) -> None:
    """The echo node (run in a subprocess): republishes /bench/ping<i> on /bench/pong<i>."""
    from rclpy.experimental import EventsExecutor

    rclpy.init()
    node = rclpy.create_node('bench_echo')
    for i in range(topics):
        pub = node.create_publisher(PointStamped, f'/bench/pong{i}', QOS)
        node.create_subscription(PointStamped, f'/bench/ping{i}', pub.publish, QOS)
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


class Driver:
    """Publishes frames on ``inputs`` and records the latency of each answer on ``outputs``."""

    def __init__(self, node, inputs: list[str], outputs: list[str], msg_type) -> None:
        self.node = node
        self.lock = threading.Lock()
        self.sent: dict[tuple[str, int], int] = {}
        self.latency_ns: list[int] = []
        self.received = 0
        self.pubs = [node.create_publisher(PointStamped, t, QOS) for t in inputs]
        self.inputs = inputs
        self.subs = [node.create_subscription(msg_type, o, partial(self._answer, t), QOS)
                     for t, o in zip(inputs, outputs, strict=True)]
        self.frame = 0
        self.frames_left = -1  # < 0: unlimited (warm-up)

    def connected(self) -> bool:
        return (all(p.get_subscription_count() > 0 for p in self.pubs)
                and all(s.get_publisher_count() > 0 for s in self.subs))

    def _answer(self, topic: str, msg) -> None:
        now = time.perf_counter_ns()
        key = (topic, stamp_to_ns(msg.header.stamp))
        with self.lock:
            sent = self.sent.pop(key, None)
            if sent is not None:
                self.latency_ns.append(now - sent)
                self.received += 1

    def publish_frame(self) -> None:
        if self.frames_left == 0:
            return
        self.frames_left -= 1
        self.frame += 1
        stamp_ns = self.frame * round(1e9 / FRAME_RATE_HZ)
        for i, (topic, pub) in enumerate(zip(self.inputs, self.pubs, strict=True)):
            u = 100.0 + 3.0 * self.frame + 10.0 * i
            msg = observation_to_msg(stamp_ns, (u, 200.0 + 0.5 * self.frame), 'cam')
            with self.lock:
                self.sent[(topic, stamp_ns)] = time.perf_counter_ns()
            pub.publish(msg)

    def reset(self) -> None:
        with self.lock:
            self.latency_ns.clear()
            self.received = 0
            self.sent.clear()
            self.frames_left = -1


def spin_for(executor, seconds: float, until=None) -> None:
    """Spin ``executor`` in this thread for ``seconds`` (or until ``until()`` holds)."""
    deadline = time.perf_counter() + seconds
    while time.perf_counter() < deadline and not (until is not None and until()):
        executor.spin_once(timeout_sec=0.005)


def run(driver: Driver, executor, rate_hz: float, duration_s: float,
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


def wait_connected(driver: Driver, executor, process: subprocess.Popen,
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


def predictor_argv(topics: list[str], model_dir: Path, all_outputs: bool,
                   executor: str) -> list[str]:
    flag = 'true' if all_outputs else 'false'
    return [sys.executable, '-m', 'uav_predict.ros.predictor_node', '--ros-args',
            '-p', f'executor:={executor}',
            '--log-level', 'warn',
            '-p', f'observation_topics:=[{",".join(repr(t) for t in topics)}]',
            '-p', f'model_dir:={model_dir}', '-p', f'publish_markers:={flag}',
            '-p', f'publish_path:={flag}']


def measure(node, executor, driver: Driver, process, rate_hz: float,
            duration_s: float) -> dict[str, float]:
    """Wait for ``process`` to connect to ``driver``, measure, then stop it and clean up."""
    try:
        wait_connected(driver, executor, process)
        return run(driver, executor, rate_hz, duration_s)
    finally:
        stop_process(process)
        for entity in driver.pubs:
            node.destroy_publisher(entity)
        for entity in driver.subs:
            node.destroy_subscription(entity)


def bench_predictor(node, executor, tracks: int, rate_hz: float, duration_s: float,
                    model_dir: Path, all_outputs: bool, kind: str) -> dict[str, float]:
    topics = [f'/bench/uav{i}/observation' for i in range(tracks)]
    process = start_process(predictor_argv(topics, model_dir, all_outputs, kind))
    driver = Driver(node, topics, [f'{t}/prediction' for t in topics], PointCloud2)
    return measure(node, executor, driver, process, rate_hz, duration_s)


def make_model(folder: Path) -> Path:
    import torch

    from uav_predict.checkpoint import save_checkpoint
    from uav_predict.model import MdnLstm, ModelConfig

    torch.manual_seed(0)
    save_checkpoint(folder / 'model.pt', MdnLstm(ModelConfig()))
    return folder


def fmt(result: dict[str, float]) -> str:
    lost = result['sent'] - result['received']
    return (f"p50 {result['p50_ms']:7.2f} ms  p99 {result['p99_ms']:7.2f} ms  "
            f"max {result['max_ms']:8.2f} ms  drift {result['drift_ms']:+7.2f} ms  "
            f"answers {result['received']}/{result['sent']}" + (f'  LOST {lost}' if lost else ''))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--duration', type=float, default=3.0, help='seconds per measurement')
    parser.add_argument('--model-dir', type=Path, default=None,
                        help='model folder (default: an untrained default-size LSTM-MDN)')
    parser.add_argument('--echo', type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.echo:
        echo_main(args.echo)
        return 0

    print(f'ROS_DOMAIN_ID={ENV["ROS_DOMAIN_ID"]}, loopback profile '
          f'{ENV["FASTRTPS_DEFAULT_PROFILES_FILE"]}')
    tmp = tempfile.TemporaryDirectory()
    model_dir = args.model_dir or make_model(Path(tmp.name))
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_driver', context=context)
    # The C++ events executor, spun in this thread: with rclpy's Python executor the driver's
    # own 100 subscriptions, not the predictor, limited the 100-track measurement.
    executor = EventsExecutor(context=context)
    executor.add_node(node)
    results: list[tuple[str, dict[str, float]]] = []
    plan = [(1, False, 'single_threaded'), (10, False, 'single_threaded'),
            (100, False, 'single_threaded'), (1, False, 'events'), (10, False, 'events'),
            (100, False, 'events'), (1, True, 'events'), (10, True, 'events'),
            (100, True, 'events')]
    try:
        for topics in (1, 100):
            echo = start_process([sys.executable, __file__, '--echo', str(topics)])
            driver = Driver(node, [f'/bench/ping{i}' for i in range(topics)],
                            [f'/bench/pong{i}' for i in range(topics)], PointStamped)
            results.append((f'DDS round trip (echo node), {topics} topic(s) @ 30 Hz',
                            measure(node, executor, driver, echo, FRAME_RATE_HZ,
                                    args.duration)))
        for tracks, all_outputs, kind in tqdm(plan, desc='latency', unit='config'):
            label = (f'{tracks:3d} tracks @ 30 Hz, {kind}, '
                     + ('cloud+markers+path' if all_outputs else 'cloud only'))
            results.append((label, bench_predictor(node, executor, tracks, FRAME_RATE_HZ,
                                                   args.duration, model_dir, all_outputs,
                                                   kind)))
        # Sustained rate: 10 tracks, cloud only, frame rate doubling until it breaks.
        best = None
        tracks = 10
        for rate in tqdm((30, 60, 120, 240, 480), desc='rate ramp', unit='step'):
            result = bench_predictor(node, executor, tracks, rate, min(args.duration, 2.0),
                                     model_dir, False, 'events')
            label = f'{tracks:3d} tracks @ {rate} Hz = {tracks * rate} obs/s, events, cloud'
            results.append((label, result))
            sustained = (result['received'] == result['sent'] and result['drift_ms'] < 5.0
                         and result['p99_ms'] < 100.0)
            if not sustained:
                break
            best = tracks * rate
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        tmp.cleanup()

    print('\nobservation -> prediction latency through loopback DDS (separate processes)')
    for label, result in results:
        print(f'  {label:58s} {fmt(result)}')
    print(f'highest sustained rate (10 tracks, events, no loss, no latency growth): '
          f'{best if best is not None else "< 300"} obs/s')
    for kind in ('single_threaded', 'events'):
        p99 = next(r['p99_ms'] for label, r in results if label.startswith('100 tracks')
                   and kind in label and 'cloud only' in label)
        print(f'target p99 < 5 ms at 100 tracks x 30 Hz ({kind}, cloud only): '
              f'p99 = {p99:.2f} ms -> ' + ('met' if p99 < 5.0 else 'NOT met'))
    return 0


if __name__ == '__main__':
    sys.exit(main())
