"""Benchmark of the bag-replay evaluation: live replay throughput against the in-process core.

Converts a synthetic 600-frame annotation into a bag, replays it with the evaluator node into
a predictor process (Kalman filter, loopback DDS) with flow control (``rate: 0``), and prints
the observations per second between the evaluator's "replaying" and "replayed" log lines.
Baseline, measured in the same run: the same observations through the predictor's core
(:class:`uav_predict.tracker.Tracker` with the node's Kalman fallback) in this process, one
``step`` per observation, i.e. the cost without middleware. Runs for some seconds.

    .venv/bin/python benchmarks/bench_replay.py [--frames N] [--in-flight K]
"""

from __future__ import annotations

import argparse
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from uav_common.bag_reader import read_observation_bag
from uav_common.dds_env import loopback_dds_env
from uav_predict.bag_convert import ConvertConfig, convert
from uav_predict.predictors.fallback import FallbackPredictor
from uav_predict.tracker import Observation, Tracker, TrackerConfig

STAMP = re.compile(r'\[(\d+\.\d+)\] \[evaluator\]: (replaying|replayed)')


def _core_rate(bag: Path) -> float:
    observations = read_observation_bag(bag).messages
    tracker = Tracker(TrackerConfig(), None, FallbackPredictor(None, horizon=12).fallback)
    start = time.perf_counter()
    for m in observations:
        tracker.step([Observation('/uav/observation', m.stamp_ns, np.array(m.uv_px))])
    return len(observations) / (time.perf_counter() - start)


def _live_rate(bag: Path, out: Path, in_flight: int) -> tuple[float, str]:
    env = loopback_dds_env()
    python = sys.executable
    predictor = subprocess.Popen(
        [python, '-m', 'uav_predict.ros.predictor_node', '--ros-args', '-p', 'use_model:=false',
         '-p', 'publish_markers:=false', '-p', 'publish_path:=false'],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        result = subprocess.run(
            [python, '-m', 'uav_predict.ros.evaluator_node', '--ros-args', '-p', f'bag:={bag}',
             '-p', f'output_dir:={out}', '-p', f'max_in_flight:={in_flight}'],
            env=env, capture_output=True, text=True, timeout=300)
    finally:
        predictor.send_signal(signal.SIGINT)
        predictor.wait(timeout=30)
    stamps = {kind: float(t) for t, kind in STAMP.findall(result.stderr)}
    if result.returncode != 0 or len(stamps) != 2:
        return float('nan'), result.stderr
    count = len(read_observation_bag(bag).messages)
    return count / (stamps['replayed'] - stamps['replaying']), result.stderr


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--frames', type=int, default=600)
    parser.add_argument('--in-flight', type=int, default=8)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        source = root / 'bench.txt'
        source.write_text(''.join(f'{100 + (i % 300)},{200 + (i % 50)},8,8\n'
                                  for i in range(args.frames)), encoding='utf-8')
        convert(source, root / 'bag', ConvertConfig())
        core = _core_rate(root / 'bag')
        live, log = _live_rate(root / 'bag', root / 'out', args.in_flight)
    print(f'observations: {args.frames + 1}, max_in_flight: {args.in_flight}')
    print(f'baseline  in-process Tracker.step (Kalman): {core:9.0f} obs/s')
    print(f'live      evaluator -> predictor over DDS : {live:9.0f} obs/s '
          f'({live / core:.2f} of the baseline)')
    if live != live:
        print(log, file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
