"""The predictor node's per-frame cost in-process: ``Tracker.step`` for N tracks, with and
without self-scoring, the shipped default model, one torch thread.

Each frame gives every track one new point (constant velocity plus label noise); the time of
``step`` is measured after the tracks are long enough for the model, so every frame is one
model call, one filter call and (with self-scoring) the scoring and combination of every
track. Printed: median and p99 ms per frame for each setting, and the ratio (target: at
most 1.5x).

    .venv/bin/python benchmarks/bench_tracker.py [--tracks 100] [--frames 300]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np
import torch

from uav_predict.predictors.registry import build_predictor
from uav_predict.tracker import Observation, Tracker, TrackerConfig


def run(tracks: int, frames: int, self_scoring: bool, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    model = build_predictor('rnn_mdn')
    kalman = build_predictor('kalman_cv', horizon=model.horizon)
    tracker = Tracker(TrackerConfig(self_scoring=self_scoring), model, kalman)
    start = rng.uniform(100, 500, (tracks, 2))
    velocity = rng.uniform(-3, 3, (tracks, 2))
    keys = [f'/uav{i}/observation' for i in range(tracks)]
    times = []
    for f in range(frames):
        uv = start + f * velocity + rng.normal(0, 1, (tracks, 2))
        batch = [Observation(k, (f + 1) * 33_333_333, uv[i], 'cam') for i, k in enumerate(keys)]
        t0 = time.perf_counter()
        tracker.step(batch)
        times.append(time.perf_counter() - t0)
    return np.array(times[20:]) * 1e3  # after the tracks are model-ready and warm


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--tracks', type=int, default=100)
    parser.add_argument('--frames', type=int, default=300)
    args = parser.parse_args()
    torch.set_num_threads(1)
    results = {}
    for setting in (False, True, False, True):  # interleaved: drift hits both alike
        results.setdefault(setting, []).append(run(args.tracks, args.frames, setting))
    for setting, label in ((False, 'model as it is'), (True, 'self-scored')):
        ms = np.concatenate(results[setting])
        print(f'{args.tracks} tracks, {label:15s}: median {np.median(ms):6.2f} ms, '
              f'p99 {np.percentile(ms, 99):6.2f} ms per frame')
    ratio = np.median(np.concatenate(results[True])) / np.median(np.concatenate(results[False]))
    print(f'self-scoring cost: {ratio:.2f}x the model alone (target <= 1.5x)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
