"""The predictor's per-frame cost on a multi-target detection cloud, in-process, by part.

One detection PointCloud2 per frame with ``--tracks`` targets (constant velocity plus label
noise) goes through what ``PredictorNode._on_detections`` does: decode the cloud, one
``Tracker.step_frame`` (model, Kalman filter, self-scoring) and pack the answer from the
prediction batches. In the same run, interleaved, the per-track way that the batched path
replaced: ``Tracker.step`` on the frame's ``Observation`` list and the answer packed from a
``select`` per track (``track_predictions_to_cloud``). Printed: median and p99 ms per frame
of each part (the model call and the self-scoring timed inside), after the tracks are
model-ready. No DDS: for end-to-end latency see ``bench_ros_latency.py --multi-target``.

    .venv/bin/python benchmarks/bench_predictor_frame.py [--tracks 100] [--frames 200]
        [--torch-threads 1] [--self-scoring on|off|both] [--model DIR [--model DIR ...]]

``--classical both`` also measures the batched frame with self-scoring's classical side the
fallback filter alone (no bank of classical experts, one context) and prints the bank's
ratio to it.

``--answer-components 3,0`` measures each answer size (``tracker.answer_components``: at
most that many Gaussians per step, 0 the full mixture) on the same frames, interleaved, and
prints the batched frame's ratio to the first; the reduction is timed as its own part.

``--coasting 0.2`` also measures the batched path with that share of the tracks missed in
every frame (absent from the cloud: they coast) and prints its ratio to the frame without
misses, interleaved in the same run.

With several ``--model`` folders (default: the shipped model), each is measured on the
same frames, interleaved with the others, e.g. a model with experts against one without.
By default every variant runs with and without self-scoring, interleaved in the one process
(the model call's speed drifts from process to process by more than self-scoring costs), and
the ratio of the batched frame's median and p99 with self-scoring to without is printed.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np
import torch

from uav_predict import tracker_forecasts
from uav_predict.predictors.registry import build_predictor
from uav_predict.ros.conversions import (
    cloud_to_detections,
    detections_to_cloud,
    prediction_batches_to_cloud,
    target_key,
    track_predictions_to_cloud,
)
from uav_predict.self_scoring.config import SelfScoringConfig
from uav_predict.tracker import Tracker, TrackerConfig

#: Self-scoring with the fallback filter alone on the classical side (``--classical both``)
FILTER_ONLY = SelfScoringConfig.filter_alone()

TOPIC = '/bench/detections'
_REDUCE = tracker_forecasts.reduce_mixture
PARTS = ('decode', 'model', 'self-scoring', 'reduce', 'tracker (rest)', 'encode', 'frame')


class _Clock:
    """Accumulates the time spent in wrapped callables."""

    def __init__(self) -> None:
        self.spent = 0.0

    def wrap(self, function: Callable) -> Callable:
        def timed(*args: object, **kwargs: object) -> object:
            start = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                self.spent += time.perf_counter() - start
        return timed


def run(batched: bool, tracks: int, frames: int, self_scoring: bool,
        seed: int = 0, model_dir: str | None = None, coasting: float = 0.0,
        scoring: SelfScoringConfig | None = None,
        answer_components: int | None = None) -> np.ndarray:
    """``[frames, len(PARTS)]`` seconds per frame and part."""
    rng = np.random.default_rng(seed)
    model = build_predictor('rnn_mdn', model_dir=model_dir)
    kalman = build_predictor('kalman_cv', horizon=model.horizon)
    answer = ({} if answer_components is None
              else {'answer_components': answer_components})
    tracker = Tracker(TrackerConfig(self_scoring=self_scoring, **answer), model, kalman,
                      scoring)
    model_clock, scoring_clock, reduce_clock = _Clock(), _Clock(), _Clock()
    model.predict = model_clock.wrap(model.predict)  # type: ignore[method-assign]
    tracker_forecasts.reduce_mixture = reduce_clock.wrap(  # type: ignore[assignment]
        _REDUCE)
    if tracker._scoring is not None:
        state = tracker._scoring
        state.observe = scoring_clock.wrap(state.observe)  # type: ignore[method-assign]
        state.combine = scoring_clock.wrap(state.combine)  # type: ignore[method-assign]
    start = rng.uniform(100, 500, (tracks, 2))
    velocity = rng.uniform(-3, 3, (tracks, 2))
    ids = np.arange(tracks)
    out = []
    misses = np.random.default_rng(seed + 1)
    for f in range(frames):
        uv = start + f * velocity + rng.normal(0, 1, (tracks, 2))
        seen = misses.random(tracks) >= coasting if f >= 20 else np.ones(tracks, bool)
        msg = detections_to_cloud((f + 1) * 33_333_333, 'cam', ids[seen], uv[seen])
        model_clock.spent = scoring_clock.spent = reduce_clock.spent = 0.0
        t0 = time.perf_counter()
        frame = cloud_to_detections(msg)
        t1 = time.perf_counter()
        if batched:
            keys = [target_key(TOPIC, i) for i in frame.ids.tolist()]
            batches = tracker.step_frame(TOPIC, frame.stamp_ns, frame.frame_id, keys,
                                         frame.uv_px, frame.ids)
            t2 = time.perf_counter()
            prediction_batches_to_cloud([(b.labels, b.prediction, b.coast, b.fallback)
                                         for b in batches], msg.header.stamp, 'cam')
        else:
            results = tracker.step(frame.observations(TOPIC))
            t2 = time.perf_counter()
            track_predictions_to_cloud([int(r.observation.key.rpartition('#')[2])
                                        for r in results], [r.prediction for r in results],
                                       msg.header.stamp, 'cam')
        t3 = time.perf_counter()
        inner = model_clock.spent + scoring_clock.spent + reduce_clock.spent
        out.append((t1 - t0, model_clock.spent, scoring_clock.spent, reduce_clock.spent,
                    t2 - t1 - inner, t3 - t2, t3 - t0))
    return np.array(out[20:])  # the tracks are model-ready after the first frames


def _cells(ms: np.ndarray) -> str:
    """Median / p99 of each part's column of ``ms [frames, parts]``, as a table row."""
    return ''.join(f'{np.median(c):9.2f} /{np.percentile(c, 99):7.2f} ' for c in ms.T)


def _compare_answers(args: argparse.Namespace, models: list[str | None],
                     scorings: list[bool], counts: list[int]) -> int:
    """The batched frame of each answer size, interleaved; ratios to the first size."""
    results: dict[tuple[str | None, bool, int], list[np.ndarray]] = {}
    for _ in range(2):  # interleaved: drift hits every variant alike
        for model_dir in models:
            for scoring in scorings:
                for count in counts:
                    results.setdefault((model_dir, scoring, count), []).append(
                        run(True, args.tracks, args.frames, scoring, model_dir=model_dir,
                            answer_components=count))
    print(f'{args.tracks} tracks, torch threads {args.torch_threads}, load average '
          f'{os.getloadavg()[0]:.2f}; batched frame, ms per frame (median / p99)')
    print(f'{"answer":34s}' + ''.join(f'{p:>20s}' for p in PARTS))
    for model_dir in models:
        for scoring in scorings:
            base = np.concatenate(results[(model_dir, scoring, counts[0])])[:, -1]
            for count in counts:
                ms = np.concatenate(results[(model_dir, scoring, count)]) * 1e3
                name = (f'{count or "full"} components, self-scoring '
                        f'{"on" if scoring else "off"}')
                print(f'{name:34s}{_cells(ms)}')
                frame = ms[:, -1] / 1e3
                print(f'{"":34s}frame / {counts[0] or "full"} components: median '
                      f'{np.median(frame) / np.median(base):.3f}x, p99 '
                      f'{np.percentile(frame, 99) / np.percentile(base, 99):.3f}x')
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--tracks', type=int, default=100)
    parser.add_argument('--frames', type=int, default=200)
    parser.add_argument('--torch-threads', type=int, default=1)
    parser.add_argument('--self-scoring', choices=('on', 'off', 'both'), default='both',
                        help='measure with self-scoring, without, or both interleaved '
                        '(default)')
    parser.add_argument('--no-self-scoring', action='store_const', const='off',
                        dest='self_scoring', help='the same as --self-scoring off')
    parser.add_argument('--model', action='append', default=None,
                        help='model folder (repeat to compare; default: the shipped model)')
    parser.add_argument('--coasting', type=float, default=0.0, metavar='SHARE',
                        help='also measure frames that miss this share of the tracks')
    parser.add_argument('--classical', choices=('bank', 'both'), default='bank',
                        help='both: also measure self-scoring with the filter alone on the '
                        'classical side (no bank, one context), interleaved')
    parser.add_argument('--answer-components', default=None, metavar='N[,N...]',
                        help='instead: the batched frame answering at most N Gaussians per '
                             'step (0: the full mixture), each N on the same frames')
    args = parser.parse_args()
    torch.set_num_threads(args.torch_threads)
    models = args.model or [None]
    scorings = {'on': [True], 'off': [False], 'both': [True, False]}[args.self_scoring]
    if args.answer_components is not None:
        counts = [int(n) for n in args.answer_components.split(',')]
        return _compare_answers(args, models, scorings, counts)
    results: dict[tuple[str | None, bool, bool], list[np.ndarray]] = {}
    coasting: dict[tuple[str | None, bool], list[np.ndarray]] = {}
    filter_only: dict[str | None, list[np.ndarray]] = {}
    for _ in range(2):  # interleaved: drift hits every variant alike
        for model_dir in models:
            for scoring in scorings:
                for batched in (False, True):
                    results.setdefault((model_dir, scoring, batched), []).append(
                        run(batched, args.tracks, args.frames, scoring, model_dir=model_dir))
                if args.coasting > 0:
                    coasting.setdefault((model_dir, scoring), []).append(
                        run(True, args.tracks, args.frames, scoring, model_dir=model_dir,
                            coasting=args.coasting))
                if args.classical == 'both' and scoring:
                    filter_only.setdefault(model_dir, []).append(
                        run(True, args.tracks, args.frames, True, model_dir=model_dir,
                            scoring=FILTER_ONLY))
    print(f'{args.tracks} tracks, torch threads {args.torch_threads}, load average '
          f'{os.getloadavg()[0]:.2f}; ms per frame (median / p99)')
    print(f'{"path":26s}' + ''.join(f'{p:>20s}' for p in PARTS))
    for model_dir in models:
        if len(models) > 1:
            print(f'model {model_dir or "(shipped)"}')
        for scoring in scorings:
            for batched, label in ((False, 'per track'), (True, 'batched')):
                ms = np.concatenate(results[(model_dir, scoring, batched)]) * 1e3
                name = f'{label}, self-scoring {"on" if scoring else "off"}'
                print(f'{name:26s}{_cells(ms)}')
        for scoring in scorings if args.coasting > 0 else ():
            with_misses = np.concatenate(coasting[(model_dir, scoring)])[:, -1]
            without = np.concatenate(results[(model_dir, scoring, True)])[:, -1]
            print(f'batched frame, self-scoring {"on" if scoring else "off"}, '
                  f'{100 * args.coasting:g} % of the tracks coasting: median '
                  f'{1e3 * np.median(with_misses):.2f} ms, p99 '
                  f'{1e3 * np.percentile(with_misses, 99):.2f} ms; against none coasting '
                  f'{np.median(with_misses) / np.median(without):.2f}x / '
                  f'{np.percentile(with_misses, 99) / np.percentile(without, 99):.2f}x')
        if model_dir in filter_only:
            bank = np.concatenate(results[(model_dir, True, True)])[:, -1]
            alone = np.concatenate(filter_only[model_dir])[:, -1]
            print(f'batched frame, self-scoring with the classical bank / the filter alone: '
                  f'median {np.median(bank) / np.median(alone):.2f}x, p99 '
                  f'{np.percentile(bank, 99) / np.percentile(alone, 99):.2f}x')
        if len(scorings) == 2:
            on, off = (np.concatenate(results[(model_dir, s, True)])[:, -1] for s in scorings)
            print(f'batched frame, self-scoring on / off: median '
                  f'{np.median(on) / np.median(off):.2f}x, p99 '
                  f'{np.percentile(on, 99) / np.percentile(off, 99):.2f}x')
    return 0


if __name__ == '__main__':
    sys.exit(main())
