"""Observation-to-prediction latency of the predictor node through loopback DDS.

Two input forms (docs/ROS_INTERFACE.md), each against a predictor in its own process
(``python -m uav_predict.ros.predictor_node``) running the shipped default model unless
``--model-dir`` names another (``--untrained``: an untrained LSTM-MDN of the default size;
``--kalman-only``: ``use_model:=false``).

**Per topic** (default): a driver node publishes one PointStamped per track per camera frame
(all tracks of a frame at once) on ``/bench/uav<i>/observation`` and timestamps the matching
``.../prediction`` PointCloud2 when it arrives. Measured in the same run:

1. the bare DDS round trip of a PointStamped through an echo node in another process
   (baseline: two DDS hops and two rclpy callbacks, no prediction);
2. latency p50/p99 for 1, 10 and 100 concurrent tracks at 30 Hz, with only the PointCloud2
   (what the evaluator consumes) and with RViz markers + path as well;
3. the highest sustained total observation rate: 10 tracks at a rising frame rate until
   predictions go missing or latency keeps growing.

    .venv/bin/python benchmarks/bench_ros_latency.py [--duration 3] [--model-dir DIR]

**Multi target** (``--multi-target``): a load generator publishes at ``--rate`` Hz one
detection PointCloud2 per frame with ``--tracks`` targets (ids 0..N-1, smooth motion,
``detections_to_cloud``) on ``/bench/detections``; the predictor
(``detection_topics:=['/bench/detections']``, markers and path off unless ``--rviz``) answers
each frame with one track-prediction cloud on ``/bench/detections/predictions``. Latency =
receive time of the answer minus send time of the frame with the same stamp, both in the load
generator (one clock). In the same run a bare DDS echo (another process that answers each
detection cloud with a serialised PointCloud2 of the size of the predictor's median answer,
only the stamp patched in) gives the floor. ``--find-max-rate`` then steps the number of
tracks (or, ``--ramp rate``, the frame rate) up until answers go missing or latency keeps
growing, and reports the highest sustained rate in track-observations/s. ``--json OUT``
writes every figure, with the load average of the machine before and after each.
Targets: p99 <= 5 ms at 100 tracks x 30 Hz, p99 <= 15 ms at 500 x 30, >= 30,000 obs/s.

    .venv/bin/python benchmarks/bench_ros_latency.py --multi-target --tracks 100 --rate 30 \
        --duration 10 --json out/bench_ros_multi.json [--torch-threads 2] [--find-max-rate]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from functools import partial
from pathlib import Path

# ros_bench sets the loopback DDS environment when it is imported: before rclpy.
from ros_bench import (
    ENV,
    FRAME_RATE_HZ,
    QOS,
    SCRIPT,
    loadavg,
    model_params,
    release,
    run,
    spin_until_shutdown,
    start_process,
    wait_connected,
)

# isort: split
import rclpy
from geometry_msgs.msg import PointStamped
from rclpy.experimental import EventsExecutor
from ros_multi_target import MAX_P99_MS, echo_multi_main, multi_main
from sensor_msgs.msg import PointCloud2
from tqdm import tqdm

from uav_common.ros.messages import stamp_to_ns
from uav_predict.ros.conversions import observation_to_msg


def echo_main(topics: int) -> None:
    """The echo node (run in a subprocess): republishes /bench/ping<i> on /bench/pong<i>."""

    rclpy.init()
    node = rclpy.create_node('bench_echo')
    for i in range(topics):
        pub = node.create_publisher(PointStamped, f'/bench/pong{i}', QOS)
        node.create_subscription(PointStamped, f'/bench/ping{i}', pub.publish, QOS)
    spin_until_shutdown(node)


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


def predictor_argv(topics: list[str], model: list[str], all_outputs: bool,
                   executor: str) -> list[str]:
    flag = 'true' if all_outputs else 'false'
    return [sys.executable, '-m', 'uav_predict.ros.predictor_node', '--ros-args',
            '-p', f'executor:={executor}',
            '--log-level', 'warn',
            '-p', f'observation_topics:=[{",".join(repr(t) for t in topics)}]',
            *model, '-p', f'publish_markers:={flag}',
            '-p', f'publish_path:={flag}']


def measure(node, executor, driver: Driver, process, rate_hz: float,
            duration_s: float) -> dict[str, float]:
    """Wait for ``process`` to connect to ``driver``, measure, then stop it and clean up."""
    before = loadavg()
    try:
        wait_connected(driver, executor, process)
        return {**run(driver, executor, rate_hz, duration_s), 'loadavg': before}
    finally:
        release(node, driver, process)


def bench_predictor(node, executor, tracks: int, rate_hz: float, duration_s: float,
                    model: list[str], all_outputs: bool, kind: str) -> dict[str, float]:
    topics = [f'/bench/uav{i}/observation' for i in range(tracks)]
    process = start_process(predictor_argv(topics, model, all_outputs, kind))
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
            f"answers {result['received']}/{result['sent']}" + (f'  LOST {lost}' if lost else '')
            + '  load ' + '/'.join(f'{x:.2f}' for x in result.get('loadavg', ())))


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--duration', type=float, default=None,
                        help='seconds per measurement (default 3, multi-target 10)')
    model = parser.add_mutually_exclusive_group()
    model.add_argument('--model-dir', type=Path, default=None,
                       help='model folder (default: the shipped default model)')
    model.add_argument('--untrained', action='store_true',
                       help='an untrained default-size LSTM-MDN (same compute as a trained one)')
    model.add_argument('--kalman-only', action='store_true',
                       help='no model: the predictor runs with use_model:=false')
    multi = parser.add_argument_group('multi-target form')
    multi.add_argument('--multi-target', action='store_true',
                       help='one detection PointCloud2 per frame instead of a topic per track')
    multi.add_argument('--tracks', type=int, default=100, help='targets per frame')
    multi.add_argument('--rate', type=float, default=30.0, help='frames per second')
    multi.add_argument('--json', type=Path, default=None, help='write the figures here')
    multi.add_argument('--torch-threads', type=lambda t: [int(x) for x in t.split(',')],
                       default=[1], metavar='N[,N...]',
                       help='predictor torch_threads; several: one run each, the best (no '
                            'loss, then lowest p99) is the headline (default 1)')
    multi.add_argument('--executor', default='events', choices=('events', 'single_threaded'))
    multi.add_argument('--rviz', action='store_true', help='markers and path on')
    multi.add_argument('--warmup', type=float, default=2.0,
                       help='seconds of load before measuring (tracks reach the model)')
    multi.add_argument('--param', '-P', action='append', default=[], metavar='NAME:=VALUE',
                       help='extra predictor parameter (repeatable)')
    multi.add_argument('--no-echo', action='store_true', help='skip the bare DDS echo')
    multi.add_argument('--echo-only', action='store_true',
                       help='only the echo (no predictor); answers of --answer-points')
    multi.add_argument('--answer-points', type=int, default=None,
                       help="echo answer size in points (default: the predictor's median)")
    multi.add_argument('--find-max-rate', action='store_true',
                       help='then step the load up until it is no longer sustained')
    multi.add_argument('--ramp', choices=('tracks', 'rate'), default='tracks')
    multi.add_argument('--ramp-factor', type=float, default=1.5)
    multi.add_argument('--ramp-steps', type=int, default=10, help='most steps up')
    multi.add_argument('--ramp-refine', type=int, default=2,
                       help='bisection steps between the last sustained and the first failed')
    multi.add_argument('--max-p99-ms', type=float, default=MAX_P99_MS,
                       help='a ramp step with a higher p99 is not sustained (default %(default)s)')
    multi.add_argument('--ramp-duration', type=float, default=None,
                       help='seconds per ramp step (default --duration)')
    parser.add_argument('--echo', type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument('--echo-multi', type=int, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.duration is None:
        args.duration = 10.0 if args.multi_target else 3.0
    if args.ramp_duration is None:
        args.ramp_duration = args.duration
    if args.tracks < 1 or args.rate <= 0 or args.duration <= 0:
        parser.error('--tracks, --rate and --duration must be positive')
    if args.multi_target and args.untrained:
        parser.error('--untrained is for the per-topic form (use --model-dir)')
    return args


def main() -> int:
    args = parse_args()
    if args.echo:
        echo_main(args.echo)
        return 0
    if args.echo_multi is not None:
        echo_multi_main(args.echo_multi)
        return 0
    if args.multi_target:
        return multi_main(args)
    return per_topic_main(args)


def per_topic_main(args: argparse.Namespace) -> int:
    print(f'ROS_DOMAIN_ID={ENV["ROS_DOMAIN_ID"]}, loopback profile '
          f'{ENV["FASTRTPS_DEFAULT_PROFILES_FILE"]}')
    tmp = tempfile.TemporaryDirectory()
    model_dir = make_model(Path(tmp.name)) if args.untrained else args.model_dir
    model = model_params(model_dir, args.kalman_only)
    print('model: ' + ('kalman only' if args.kalman_only else str(model_dir) if model_dir
                       else 'shipped default'))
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
            echo = start_process([sys.executable, str(SCRIPT), '--echo', str(topics)])
            driver = Driver(node, [f'/bench/ping{i}' for i in range(topics)],
                            [f'/bench/pong{i}' for i in range(topics)], PointStamped)
            results.append((f'DDS round trip (echo node), {topics} topic(s) @ 30 Hz',
                            measure(node, executor, driver, echo, FRAME_RATE_HZ,
                                    args.duration)))
        for tracks, all_outputs, kind in tqdm(plan, desc='latency', unit='config'):
            label = (f'{tracks:3d} tracks @ 30 Hz, {kind}, '
                     + ('cloud+markers+path' if all_outputs else 'cloud only'))
            results.append((label, bench_predictor(node, executor, tracks, FRAME_RATE_HZ,
                                                   args.duration, model, all_outputs,
                                                   kind)))
        # Sustained rate: 10 tracks, cloud only, frame rate doubling until it breaks.
        best = None
        tracks = 10
        for rate in tqdm((30, 60, 120, 240, 480), desc='rate ramp', unit='step'):
            result = bench_predictor(node, executor, tracks, rate, min(args.duration, 2.0),
                                     model, False, 'events')
            label = f'{tracks:3d} tracks @ {rate} Hz = {tracks * rate} obs/s, events, cloud'
            results.append((label, result))
            kept_up = (result['received'] == result['sent'] and result['drift_ms'] < 5.0
                       and result['p99_ms'] < 100.0)
            if not kept_up:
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
