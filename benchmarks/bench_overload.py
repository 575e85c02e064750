"""The predictor node under overload: memory stays bounded and every drop is reported.

A load process publishes PointStamped observations on ``--tracks`` topics as fast as one
Python publisher can (tens of thousands per second, far more than the node predicts), each
topic stamped at a steady 30 Hz camera rate, for ``--duration`` seconds. The predictor (the
shipped default model, RViz output on, as configured by default) runs in its own process, on
loopback DDS. Printed:

* the predictor's resident memory before the load, at its peak (``VmHWM``) and after it, and
  the growth, against the bound of +300 MB;
* observations sent, received by the node, predicted, and the drops the node reported (lost
  upstream, invalid, shed when behind) against the drops made (sent - predicted). Each
  stream ends with a NaN frame once the node has drained, so that frames lost at the very
  end are a stamp gap too (a loss is visible only when a later frame of the stream arrives);
* the predictions' lag behind their observation at the end of the load (how recent what is
  processed stays).

    .venv/bin/python benchmarks/bench_overload.py [--duration 60] [--tracks 100]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

from uav_common.dds_env import apply_loopback_dds_env

_PARENT_DOMAIN = os.environ.get('UAV_TRAJ_BENCH_DOMAIN')
ENV = apply_loopback_dds_env(int(_PARENT_DOMAIN) if _PARENT_DOMAIN else None)
ENV['UAV_TRAJ_BENCH_DOMAIN'] = ENV['ROS_DOMAIN_ID']

FRAME_NS = round(1e9 / 30.0)
RSS_BOUND_MB = 300.0


def topics_of(count: int) -> list[str]:
    return [f'/load/uav{i}/observation' for i in range(count)]


def load_main(tracks: int, duration_s: float, result_path: str) -> None:
    """The load process: publish as fast as possible, count answers and their lag."""
    import threading

    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2

    from uav_common.ros.messages import stamp_to_ns
    from uav_predict.ros.conversions import observation_to_msg

    rclpy.init()
    node = rclpy.create_node('bench_load')
    qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    topics = topics_of(tracks)
    publishers = [node.create_publisher(PointStampedType(), t, qos) for t in topics]
    lock = threading.Lock()
    state = {'answered': 0, 'last_answer_frame': 0}

    def answer(msg: PointCloud2) -> None:
        with lock:
            state['answered'] += 1
            state['last_answer_frame'] = max(state['last_answer_frame'],
                                             stamp_to_ns(msg.header.stamp) // FRAME_NS)

    subscriptions = [node.create_subscription(PointCloud2, f'{t}/prediction', answer, qos)
                     for t in topics]
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    def spin() -> None:
        with contextlib.suppress(ExternalShutdownException):
            executor.spin()

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    deadline = time.monotonic() + 60.0
    while not (all(p.get_subscription_count() for p in publishers)
               and all(s.get_publisher_count() for s in subscriptions)):
        if time.monotonic() > deadline:
            raise SystemExit('load: the predictor did not come up')
        time.sleep(0.05)
    Path(result_path + '.connected').write_text('')
    time.sleep(1.0)  # the parent reads the predictor's memory before the load
    sent, frame = 0, 0
    start = time.monotonic()
    lag_frames = []
    while time.monotonic() - start < duration_s:
        frame += 1
        for i, publisher in enumerate(publishers):
            publisher.publish(observation_to_msg(frame * FRAME_NS,
                                                 (100.0 + 0.5 * (frame % 1000) + i, 200.0),
                                                 'cam'))
        sent += len(publishers)
        if frame % 300 == 0:
            with lock:
                lag_frames.append(frame - state['last_answer_frame'])
    elapsed = time.monotonic() - start
    # Let the node drain what it still holds, then close every stream with a NaN frame (the
    # sender's 'target gone'), so that the frames lost at the end show up as a stamp gap too.
    previous = -1
    for _ in range(60):
        time.sleep(0.5)
        with lock:
            if state['answered'] == previous:
                break
            previous = state['answered']
    for publisher in publishers:
        publisher.publish(observation_to_msg((frame + 1) * FRAME_NS, (math.nan, math.nan),
                                             'cam'))
        time.sleep(0.002)
    time.sleep(2.0)
    with lock:
        answered = state['answered']
    Path(result_path).write_text(json.dumps({
        'sent': sent, 'answered_seen_by_load': answered, 'rate_per_s': sent / elapsed,
        'lag_frames_last': lag_frames[-1] if lag_frames else None,
        'lag_frames_max': max(lag_frames) if lag_frames else None}))
    rclpy.try_shutdown()  # ends executor.spin() in the other thread
    spinner.join(timeout=5.0)


def PointStampedType():  # noqa: N802 - a type, imported late (after the DDS environment)
    from geometry_msgs.msg import PointStamped

    return PointStamped


def rss_mb(pid: int, field: str = 'VmRSS') -> float:
    text = Path(f'/proc/{pid}/status').read_text()
    match = re.search(rf'^{field}:\s+(\d+) kB', text, re.MULTILINE)
    return int(match.group(1)) / 1024 if match else float('nan')


SUMMARY = re.compile(r'(\d+) predictions,.*inputs: (\d+) input messages received, (\d+) dropped '
                     r'\((\d+) lost upstream, (\d+) invalid, (\d+) shed when behind\)')


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--duration', type=float, default=60.0, help='seconds of overload')
    parser.add_argument('--tracks', type=int, default=100, help='topics (one target each)')
    parser.add_argument('--model-dir', default='', help='model folder (default: shipped)')
    parser.add_argument('--param', action='append', default=[], metavar='NAME:=VALUE',
                        help='a predictor parameter (repeatable)')
    parser.add_argument('--load', action='store_true', help=argparse.SUPPRESS)
    parser.add_argument('--result', default='', help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.load:
        load_main(args.tracks, args.duration, args.result)
        return 0
    topics = topics_of(args.tracks)
    log = tempfile.TemporaryFile(mode='w+')  # noqa: SIM115 - lives as long as the process
    predictor = subprocess.Popen(
        [sys.executable, '-m', 'uav_predict.ros.predictor_node', '--ros-args',
         '-p', f'observation_topics:=[{",".join(repr(t) for t in topics)}]',
         *(['-p', f'model_dir:={args.model_dir}'] if args.model_dir else []),
         *[word for param in args.param for word in ('-p', param)]],
        env=ENV, stdout=log, stderr=subprocess.STDOUT, text=True)
    with tempfile.TemporaryDirectory() as folder:
        result_path = Path(folder) / 'load.json'
        load = subprocess.Popen([sys.executable, __file__, '--load', '--tracks',
                                 str(args.tracks), '--duration', str(args.duration),
                                 '--result', str(result_path)], env=ENV)
        before = float('nan')
        connected = Path(f'{result_path}.connected')
        while load.poll() is None and predictor.poll() is None:
            if connected.exists() and before != before:
                before = rss_mb(predictor.pid)
            time.sleep(0.2)
        after = rss_mb(predictor.pid) if predictor.poll() is None else float('nan')
        peak = rss_mb(predictor.pid, 'VmHWM') if predictor.poll() is None else float('nan')
        predictor.send_signal(signal.SIGINT)
        try:
            predictor.wait(timeout=30)
        except subprocess.TimeoutExpired:
            predictor.kill()
            predictor.wait()
        log.seek(0)
        output = log.read()
        if not result_path.exists():
            print(output[-3000:])
            print('the load process gave no result')
            return 1
        result = json.loads(result_path.read_text())
    growth = after - before
    print(f'overload: {args.tracks} topics, {args.duration:g} s, '
          f'{result["rate_per_s"]:,.0f} observations/s offered (30 Hz stamps per topic)')
    print(f'predictor RSS: before {before:.0f} MB, peak {peak:.0f} MB, after {after:.0f} MB; '
          f'growth {growth:+.0f} MB (bound +{RSS_BOUND_MB:.0f} MB: '
          f'{"ok" if growth <= RSS_BOUND_MB else "EXCEEDED"})')
    print(f'predictions seen by the load process: {result["answered_seen_by_load"]}')
    match = SUMMARY.search(output)
    if match is None:  # e.g. a predictor version without input accounting
        print('the predictor reported no input accounting in its shutdown line')
        return 1
    predicted, received, dropped, upstream, invalid, shed = map(int, match.groups())
    sent = result['sent']
    made = sent - predicted
    print(f'observations: sent {sent} (+{args.tracks} closing NaN), received by the node '
          f'{received}, predicted {predicted}')
    print(f'drops reported {dropped} (lost upstream {upstream}, invalid {invalid}, shed '
          f'{shed}); drops made (sent - predicted) {made}; difference {made - dropped}')
    print(f'prediction lag at the end of the load: {result["lag_frames_last"]} frames '
          f'(max {result["lag_frames_max"]}) behind the newest observation')
    return 0


if __name__ == '__main__':
    sys.exit(main())
