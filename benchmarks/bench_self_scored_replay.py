"""Benchmark: the self-scored row of ``uav-predict evaluate`` (``rnn_mdn``: every frame of every
track replayed through self-scoring) against the model's own row (``rnn_mdn_raw``).

Both are scored on the same windows in one process, alternately (``--repeats`` times each), so
that a machine busy with other work slows them alike; printed: each run's wall and CPU time,
the medians and their ratio (the target: at most 3x), and the self-scored row's time
split into the experts' forecasts and the scoring recursion.

Usage: ``.venv/bin/python benchmarks/bench_self_scored_replay.py [--data ../shared/data]
[--model DIR] [--repeats 1]``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from uav_predict.data.annotations import read_annotations
from uav_predict.data.windows import cut_windows
from uav_predict.evaluation import build_predictors, evaluate_predictors
from uav_predict.self_scoring import offline

ROOT = Path(__file__).resolve().parents[1]


class _Timed:
    """Wall time spent in one module function (wrapped in place while the benchmark runs)."""

    def __init__(self, name: str) -> None:
        self.name, self.real, self.seconds = name, getattr(offline, name), 0.0
        setattr(offline, name, self)

    def __call__(self, *args: object, **kwargs: object) -> object:
        start = time.perf_counter()
        try:
            return self.real(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--data', type=Path, default=ROOT.parent / 'shared' / 'data')
    parser.add_argument('--model', type=Path, default=None)
    parser.add_argument('--repeats', type=int, default=1)
    args = parser.parse_args()
    tracks = read_annotations(args.data / 'anti_uav410' / 'val')
    windows = cut_windows(tracks)
    predictors, _ = build_predictors(['rnn_mdn', 'rnn_mdn_raw'], args.model, True)
    forecasts, recursion = _Timed('_chunk_forecasts'), _Timed('_score_track')
    times: dict[str, list[float]] = {p.name: [] for p in predictors}
    for _ in range(args.repeats):
        for predictor in predictors:
            wall, cpu = time.perf_counter(), time.process_time()
            evaluate_predictors([predictor], windows, tracks=tracks)
            wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
            times[predictor.name].append(wall)
            print(f'{predictor.name:>12s}: {wall:7.1f} s wall, {cpu:7.1f} s CPU')
    median = {name: statistics.median(values) for name, values in times.items()}
    print(f'rnn_mdn / rnn_mdn_raw: {median["rnn_mdn"] / median["rnn_mdn_raw"]:.2f}x '
          f'(medians {median["rnn_mdn"]:.1f} s and {median["rnn_mdn_raw"]:.1f} s, '
          f'{len(windows)} windows)')
    print(f'rnn_mdn per run: forecasts of the experts {forecasts.seconds / args.repeats:.1f} '
          f's, scoring recursion {recursion.seconds / args.repeats:.1f} s')


if __name__ == '__main__':
    main()
