"""The multi-target form of ``bench_ros_latency.py`` (``--multi-target``; see its docstring):
a load generator that publishes one detection PointCloud2 of every target per frame, the
predictor's answers timed against it, a bare DDS echo of the same answer size as the floor,
and the ramp to the highest sustained rate.
"""

from __future__ import annotations

import argparse
import json
import struct
import subprocess
import sys
import threading
import time

# ros_bench sets the loopback DDS environment when it is imported: before rclpy.
from ros_bench import (
    ENV,
    QOS,
    SCRIPT,
    loadavg,
    model_params,
    process_log_tail,
    release,
    run,
    spin_for,
    spin_until_shutdown,
    start_process,
    wait_connected,
)

# isort: split
import numpy as np
import rclpy
from rclpy.experimental import EventsExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2

from uav_predict.ros.conversions import detections_to_cloud

DETECTION_TOPIC = '/bench/detections'
ANSWER_TOPIC = f'{DETECTION_TOPIC}/predictions'
ECHO_DETECTION_TOPIC = '/bench/echo/detections'
ECHO_ANSWER_TOPIC = '/bench/echo/predictions'
CAMERA_FRAME = 'bench_camera'
#: The benchmarked predictor's fully qualified name (its diagnostics' ``hardware_id``).
PREDICTOR = '/predictor'
#: Track-prediction point: ``id`` (uint32) and eight float32 fields (docs/ROS_INTERFACE.md).
TRACK_POINT_STEP = 36
#: A ramp step is sustained when nothing is lost, the median latency of the second half of
#: the run exceeds that of the first half by less than this plus ``DRIFT_SHARE`` of the
#: median (a backlog grows without bound), and p99 stays under ``--max-p99-ms`` (default
#: ``MAX_P99_MS``: three frames at 30 Hz, the per-topic ramp's bound).
DRIFT_MS = 5.0
DRIFT_SHARE = 0.2
MAX_P99_MS = 100.0


def cdr_stamp_ns(raw: bytes) -> int:
    """``header.stamp`` of a serialised (little-endian CDR) message that starts with a Header."""
    sec, nanosec = struct.unpack_from('<iI', raw, 4)
    return sec * 1_000_000_000 + nanosec


def cdr_cloud_width(raw: bytes) -> int:
    """``width`` of a serialised little-endian PointCloud2 (after the header's frame_id)."""
    length, = struct.unpack_from('<I', raw, 12)
    offset = 16 + length
    offset += -(offset - 4) % 4  # CDR aligns relative to the end of the 4-byte encapsulation
    return struct.unpack_from('<I', raw, offset + 4)[0]  # height, then width


def answer_template(points: int, point_step: int = TRACK_POINT_STEP) -> bytearray:
    """A serialised track-prediction-sized PointCloud2 (zero data) whose stamp gets patched."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import PointField

    from uav_common.cloud_layout import TRACK_PREDICTION_FIELDS

    msg = PointCloud2()
    msg.header.frame_id = CAMERA_FRAME
    msg.height, msg.width = 1, points
    msg.fields = [PointField(name=name, offset=4 * i, count=1,
                             datatype=PointField.UINT32 if i == 0 else PointField.FLOAT32)
                  for i, name in enumerate(TRACK_PREDICTION_FIELDS)]
    msg.is_bigendian, msg.is_dense = False, True
    msg.point_step = point_step
    msg.row_step = point_step * points
    msg.data = bytes(point_step * points)
    return bytearray(serialize_message(msg))


def echo_multi_main(points: int) -> None:
    """The bare echo (run in a subprocess): answers every detection cloud on
    ``ECHO_DETECTION_TOPIC`` with a PointCloud2 of ``points`` track-prediction points on
    ``ECHO_ANSWER_TOPIC``, same stamp. Raw bytes both ways: no decoding, no building."""
    rclpy.init()
    node = rclpy.create_node('bench_echo_multi')
    template = answer_template(points)
    pub = node.create_publisher(PointCloud2, ECHO_ANSWER_TOPIC, QOS)

    def answer(raw: bytes) -> None:
        template[4:12] = raw[4:12]
        pub.publish(bytes(template))

    node.create_subscription(PointCloud2, ECHO_DETECTION_TOPIC, answer, QOS, raw=True)
    spin_until_shutdown(node)


class MultiDriver:
    """The load generator: one detection cloud of ``tracks`` targets per frame on ``input``,
    the latency of each answer on ``output`` (a raw subscription: only the stamp and the
    width are read, so decoding large answers costs the generator nothing)."""

    def __init__(self, node, tracks: int, rate_hz: float, input_topic: str,
                 output_topic: str, seed: int = 0) -> None:
        self.node = node
        self.lock = threading.Lock()
        self.sent: dict[int, int] = {}
        self.latency_ns: list[int] = []
        self.widths: list[int] = []
        self.answer_bytes = 0
        self.last_answer: bytes | None = None
        self.received = 0
        self.send_times: list[int] = []
        self.period_ns = round(1e9 / rate_hz)
        self.pubs = [node.create_publisher(PointCloud2, input_topic, QOS)]
        self.subs = [node.create_subscription(PointCloud2, output_topic, self._answer, QOS,
                                              raw=True)]
        self.ids = np.arange(tracks, dtype=np.uint32)
        rng = np.random.default_rng(seed)
        # Smooth motion: each target on its own Lissajous figure inside a 1920 x 1080 image,
        # at most about 25 px per frame at 30 Hz.
        self.centre = np.column_stack([rng.uniform(560, 1360, tracks),
                                       rng.uniform(340, 740, tracks)])
        self.amplitude = np.column_stack([rng.uniform(100, 500, tracks),
                                          rng.uniform(50, 280, tracks)])
        self.omega = 2 * np.pi * rng.uniform(0.05, 0.25, (tracks, 2))
        self.phase = rng.uniform(0, 2 * np.pi, (tracks, 2))
        self.frame = 0
        self.frames_left = -1  # < 0: unlimited (warm-up)

    def connected(self) -> bool:
        return (all(p.get_subscription_count() > 0 for p in self.pubs)
                and all(s.get_publisher_count() > 0 for s in self.subs))

    def positions(self, stamp_ns: int) -> np.ndarray:
        t = stamp_ns * 1e-9
        return self.centre + self.amplitude * np.sin(self.omega * t + self.phase)

    def _answer(self, raw: bytes) -> None:
        now = time.perf_counter_ns()
        stamp_ns = cdr_stamp_ns(raw)
        with self.lock:
            sent = self.sent.pop(stamp_ns, None)
            if sent is not None:
                self.latency_ns.append(now - sent)
                self.received += 1
                self.widths.append(cdr_cloud_width(raw))
                self.answer_bytes = len(raw)
                self.last_answer = raw

    def publish_frame(self) -> None:
        if self.frames_left == 0:
            return
        self.frames_left -= 1
        self.frame += 1
        stamp_ns = 1_000_000_000 + self.frame * self.period_ns  # after the epoch, increasing
        msg = detections_to_cloud(stamp_ns, CAMERA_FRAME, self.ids, self.positions(stamp_ns))
        with self.lock:
            now = time.perf_counter_ns()
            self.sent[stamp_ns] = now
            if self.frames_left >= 0:
                self.send_times.append(now)
        self.pubs[0].publish(msg)

    def reset(self) -> None:
        with self.lock:
            self.latency_ns.clear()
            self.widths.clear()
            self.send_times.clear()
            self.received = 0
            self.sent.clear()
            self.frames_left = -1


#: The predictor's default ``tracker.max_tracks``; more tracks than this get it raised.
DEFAULT_MAX_TRACKS = 1000


def multi_predictor_argv(args: argparse.Namespace, torch_threads: int, tracks: int) -> list[str]:
    """The predictor's command line; ``tracker.max_tracks`` raised to ``tracks`` if needed
    (unless ``--param`` sets it), so that a ramp measures capacity, not the memory bound."""
    flag = 'true' if args.rviz else 'false'
    argv = [sys.executable, '-m', 'uav_predict.ros.predictor_node', '--ros-args',
            '--log-level', 'warn',
            '-p', f'detection_topics:=[{DETECTION_TOPIC!r}]', '-p', 'observation_topics:=[]',
            '-p', f'executor:={args.executor}', '-p', f'torch_threads:={torch_threads}',
            *model_params(args.model_dir, args.kalman_only),
            '-p', f'publish_markers:={flag}', '-p', f'publish_path:={flag}']
    for param in args.param:
        argv += ['-p', param]
    if tracks > DEFAULT_MAX_TRACKS and not any(p.startswith('tracker.max_tracks:=')
                                               for p in args.param):
        argv += ['-p', f'tracker.max_tracks:={tracks}']
    return argv


def describe_answer(raw: bytes) -> dict:
    """Tracks and mixture components in one serialised track-prediction answer."""
    from rclpy.serialization import deserialize_message

    from uav_common.ros.messages import MessageError
    from uav_predict.ros.conversions import cloud_to_track_predictions

    try:
        forecasts = cloud_to_track_predictions(deserialize_message(raw, PointCloud2))
    except MessageError as exc:
        return {'error': str(exc)}
    components = [int(p.weight.shape[-1]) for p in forecasts.values()]
    steps = {int(p.mean_px.shape[1]) for p in forecasts.values()}
    return {'tracks': len(forecasts), 'steps': sorted(steps),
            'components': {str(k): components.count(k) for k in sorted(set(components))}}


def measure_multi(node, executor, driver: MultiDriver, process: subprocess.Popen,
                  rate_hz: float, duration_s: float, warmup_s: float,
                  decode: bool = True) -> dict:
    """:func:`measure` for the multi-target driver, with the load average and the answers'
    size (and, ``decode``, what the last answer holds); the process's last log lines (its
    shutdown summary) are kept."""
    before = loadavg()
    try:
        wait_connected(driver, executor, process)
        result = run(driver, executor, rate_hz, duration_s, warmup_s=warmup_s)
    finally:
        release(node, driver, process)
    with driver.lock:
        widths = np.array(driver.widths)
        sends = np.array(driver.send_times, dtype=float)
        answer_bytes = driver.answer_bytes
        last = driver.last_answer
    result = {'sent': result['sent'], 'answered': result['received'],
              'lost': result['sent'] - result['received'],
              **{k: round(v, 3) for k, v in result.items() if k.endswith('_ms')}}
    result['answer_points'] = int(np.median(widths)) if widths.size else 0
    result['answer_bytes'] = answer_bytes
    result['achieved_rate_hz'] = (round((sends.size - 1) / ((sends[-1] - sends[0]) * 1e-9), 2)
                                  if sends.size > 1 else 0.0)
    if decode and last is not None:
        result['last_answer'] = describe_answer(last)
    result['loadavg_before'] = before
    result['loadavg_after'] = loadavg()
    result['log_tail'] = process_log_tail(process)
    return result


class ModelWatch:
    """The predictor's latched ``/predictor/model`` String: what actually predicts."""

    def __init__(self, node) -> None:
        from rclpy.qos import DurabilityPolicy
        from std_msgs.msg import String

        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.text: str | None = None
        self.sub = node.create_subscription(String, '/predictor/model', self._got, qos)

    def _got(self, msg) -> None:
        self.text = msg.data

    def take(self) -> dict | str | None:
        text, self.text = self.text, None
        if text is None:
            return None
        try:
            return json.loads(text)
        except ValueError:
            return text


class DiagnosticsWatch:
    """The predictor's ``/diagnostics`` (per period: its own arrival-to-publish latency,
    drops, tracks), kept with their receive times to cut out the measured window."""

    KEYS = ('latency p50 ms', 'latency p99 ms', 'live tracks', 'tracks refused', 'dropped',
            'dropped shed', 'predictions model', 'predictions fallback')

    def __init__(self, node) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        self.lock = threading.Lock()
        self.samples: list[tuple[int, dict[str, str]]] = []
        self.sub = node.create_subscription(DiagnosticArray, '/diagnostics', self._got, 10)

    def _got(self, msg) -> None:
        now = time.perf_counter_ns()
        for status in msg.status:
            if status.hardware_id == PREDICTOR:
                with self.lock:
                    self.samples.append((now, {v.key: v.value for v in status.values}))

    def summary(self, start_ns: int, end_ns: int) -> dict | None:
        """The periods that ended in ``[start_ns, end_ns]``; then forget everything."""
        with self.lock:
            periods = [v for t, v in self.samples if start_ns <= t <= end_ns]
            self.samples.clear()
        if not periods:
            return None

        def numbers(key: str) -> list[float]:
            return [float(v[key]) for v in periods if key in v and v[key] != 'nan']

        p50, p99 = numbers('latency p50 ms'), numbers('latency p99 ms')
        out = {'periods': len(periods),
               'node_p50_ms_median': round(float(np.median(p50)), 3) if p50 else None,
               'node_p99_ms_max': round(max(p99), 3) if p99 else None}
        for key in ('dropped', 'dropped shed', 'tracks refused', 'predictions model',
                    'predictions fallback'):
            values = numbers(key)
            out[key.replace(' ', '_')] = (int(sum(values)) if key not in ('tracks refused',)
                                          else int(max(values, default=0)))
        out['live_tracks_max'] = int(max(numbers('live tracks'), default=0))
        return out


def bench_multi_predictor(node, executor, args: argparse.Namespace, tracks: int,
                          rate_hz: float, duration_s: float, torch_threads: int,
                          watch: ModelWatch, diagnostics: DiagnosticsWatch) -> dict:
    process = start_process(multi_predictor_argv(args, torch_threads, tracks))
    driver = MultiDriver(node, tracks, rate_hz, DETECTION_TOPIC, ANSWER_TOPIC)
    result = measure_multi(node, executor, driver, process, rate_hz, duration_s, args.warmup)
    spin_for(executor, 0.1)
    result['predictor_model'] = watch.take()
    sends = driver.send_times
    # diagnostics periods (1 s) that ended within the measurement, the first one excluded
    result['predictor_diagnostics'] = (diagnostics.summary(sends[0] + 1_000_000_000,
                                                           sends[-1] + 500_000_000)
                                       if sends else None)
    return {'tracks': tracks, 'rate_hz': rate_hz, 'track_obs_per_s': round(tracks * rate_hz),
            'torch_threads': torch_threads, **result}


def bench_multi_echo(node, executor, args: argparse.Namespace, tracks: int, rate_hz: float,
                     duration_s: float, points: int) -> dict:
    process = start_process([sys.executable, str(SCRIPT), '--echo-multi', str(points)])
    driver = MultiDriver(node, tracks, rate_hz, ECHO_DETECTION_TOPIC, ECHO_ANSWER_TOPIC)
    result = measure_multi(node, executor, driver, process, rate_hz, duration_s,
                           min(args.warmup, 1.0), decode=False)
    return {'tracks': tracks, 'rate_hz': rate_hz, **result}


def sustained(result: dict, max_p99_ms: float = MAX_P99_MS) -> bool:
    """No answer lost, every track in the answers (none refused), no growing backlog, p99
    bounded (see :data:`DRIFT_MS`)."""
    answer = result.get('last_answer') or {}
    diagnostics = result.get('predictor_diagnostics') or {}
    return (result['answered'] == result['sent'] and result['sent'] > 0
            and answer.get('tracks', result['tracks']) == result['tracks']
            and not diagnostics.get('tracks_refused')
            and result['drift_ms'] < DRIFT_MS + DRIFT_SHARE * result['p50_ms']
            and result['p99_ms'] < max_p99_ms)


def line(result: dict) -> str:
    load = '/'.join(f'{x:.2f}' for x in result['loadavg_before'])
    return (f"{result['tracks']:5d} tracks x {result['rate_hz']:g} Hz "
            f"(torch {result.get('torch_threads', '-')}): "
            f"p50 {result['p50_ms']:7.2f}  p99 {result['p99_ms']:7.2f}  "
            f"max {result['max_ms']:8.2f}  drift {result['drift_ms']:+7.2f} ms  "
            f"answered {result['answered']}/{result['sent']}  "
            f"{result['answer_points']} pts/answer  load {load}"
            + (f"  (node's own p50 {diag['node_p50_ms_median']} p99 {diag['node_p99_ms_max']} ms)"
               if (diag := result.get('predictor_diagnostics')) else ''))


def multi_main(args: argparse.Namespace) -> int:
    print(f'ROS_DOMAIN_ID={ENV["ROS_DOMAIN_ID"]}, loopback profile '
          f'{ENV["FASTRTPS_DEFAULT_PROFILES_FILE"]}, load average {loadavg()}', flush=True)
    threads = args.torch_threads
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_load_generator', context=context)
    executor = EventsExecutor(context=context)
    executor.add_node(node)
    watch = ModelWatch(node)
    diagnostics = DiagnosticsWatch(node)
    model = ('kalman only (use_model:=false)' if args.kalman_only
             else str(args.model_dir) if args.model_dir else 'shipped default')
    out: dict = {'tracks': args.tracks, 'rate_hz': args.rate, 'duration_s': args.duration,
                 'warmup_s': args.warmup, 'executor': args.executor, 'model': model,
                 'rviz': args.rviz, 'torch_threads': threads[0], 'params': args.param}
    try:
        runs = []
        if not args.echo_only:
            for n in threads:
                result = bench_multi_predictor(node, executor, args, args.tracks, args.rate,
                                               args.duration, n, watch, diagnostics)
                print('predictor ' + line(result), flush=True)
                runs.append(result)
        main_run = min(runs, key=lambda r: (r['lost'], r['p99_ms'])) if runs else None
        points = args.answer_points
        if points is None:
            points = main_run['answer_points'] if main_run and main_run['answer_points'] \
                else args.tracks * 12
        echo = None
        if not args.no_echo:
            echo = bench_multi_echo(node, executor, args, args.tracks, args.rate,
                                    args.duration, points)
            print('echo      ' + line(echo), flush=True)
        if main_run is not None:
            out.update({k: main_run.get(k) for k in (
                'p50_ms', 'p99_ms', 'max_ms', 'drift_ms', 'sent', 'answered', 'lost',
                'answer_points', 'answer_bytes', 'achieved_rate_hz', 'track_obs_per_s',
                'torch_threads', 'loadavg_before', 'loadavg_after', 'predictor_model',
                'last_answer', 'predictor_diagnostics')})
            out['runs'] = runs
        else:
            out.update({'p50_ms': None, 'p99_ms': None, 'sent': 0, 'answered': 0})
        out.update({'echo_p50_ms': echo and echo['p50_ms'], 'echo_p99_ms': echo and echo['p99_ms'],
                    'echo': echo, 'echo_answer_points': points})
        if args.find_max_rate and not args.echo_only:
            out['max_rate'] = find_max_rate(node, executor, args, main_run, watch, diagnostics)
            print(f"highest sustained rate: {out['max_rate']['max_track_obs_per_s']} "
                  'track-observations/s', flush=True)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    out['loadavg_end'] = loadavg()
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1) + '\n')
        print(f'wrote {args.json}')
    return 0


def find_max_rate(node, executor, args: argparse.Namespace, first: dict | None,
                  watch: ModelWatch, diagnostics: DiagnosticsWatch) -> dict:
    """Step tracks (``--ramp tracks``, at ``--rate``) or the frame rate (``--ramp rate``, at
    ``--tracks``) up by ``--ramp-factor`` from the main measurement until a step is not
    :func:`sustained`, then bisect ``--ramp-refine`` times between the last sustained and the
    first failed step; the highest sustained step is the answer. The bare echo then runs at
    the first failed load (same answer size) to tell the transport's limit from the node's."""
    threads = first['torch_threads'] if first else args.torch_threads[0]
    tracks, rate = args.tracks, args.rate
    steps = []

    def step(tracks: int, rate: float) -> dict:
        result = bench_multi_predictor(node, executor, args, tracks, rate,
                                       args.ramp_duration, threads, watch, diagnostics)
        print('ramp      ' + line(result), flush=True)
        return result

    def record(result: dict) -> bool:
        ok = sustained(result, args.max_p99_ms)
        steps.append({**{k: v for k, v in result.items() if k != 'log_tail'},
                      'sustained': ok})
        return ok

    def load(value: float) -> tuple[int, float]:
        return (round(value), rate) if args.ramp == 'tracks' else (tracks, round(value, 1))

    best, failed = None, None
    result = first
    value = float(tracks if args.ramp == 'tracks' else rate)
    for _ in range(args.ramp_steps):
        if result is None:
            result = step(*load(value))
        if not record(result):
            failed = result
            break
        best, result = result, None
        value = max(value + 1, value * args.ramp_factor) if args.ramp == 'tracks' \
            else value * args.ramp_factor
    while best is None and failed is not None and len(steps) < 2 * args.ramp_steps:
        value = value / args.ramp_factor  # the first step failed: step down instead
        if (args.ramp == 'tracks' and value < 1) or value < 0.5:
            break
        if record(step(*load(value))):
            best = steps[-1]
        else:
            failed = steps[-1]
    if best is not None and failed is not None:
        key = 'tracks' if args.ramp == 'tracks' else 'rate_hz'
        low, high = float(best[key]), float(failed[key])
        for _ in range(args.ramp_refine):
            middle = (low + high) / 2
            if (args.ramp == 'tracks' and round(middle) in (round(low), round(high))) \
                    or high - low < 1:
                break
            if record(step(*load(middle))):
                low, best = middle, steps[-1]
            else:
                high, failed = middle, steps[-1]
    echo = None
    if failed is not None and not args.no_echo:
        echo = bench_multi_echo(node, executor, args, failed['tracks'], failed['rate_hz'],
                                args.ramp_duration,
                                failed['answer_points'] or failed['tracks'] * 12)
        print('echo      ' + line(echo), flush=True)
    return {'ramp': args.ramp, 'criteria': {'lost': 0, 'drift_ms_below':
                                            f'{DRIFT_MS} + {DRIFT_SHARE} * p50',
                                            'p99_ms_below': args.max_p99_ms},
            'max_track_obs_per_s': best['track_obs_per_s'] if best else 0,
            'max_tracks': best['tracks'] if best else 0,
            'max_rate_hz': best['rate_hz'] if best else 0,
            'p99_ms_at_max': best['p99_ms'] if best else None,
            'first_failed': failed and {k: failed[k] for k in (
                'tracks', 'rate_hz', 'track_obs_per_s', 'p99_ms', 'drift_ms', 'sent',
                'answered')},
            'echo_at_first_failed': echo and {k: v for k, v in echo.items() if k != 'log_tail'},
            'limited_by_steps': failed is None,
            'steps': steps}
