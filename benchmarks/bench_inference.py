"""Benchmark: the default model's ensemble prediction, the fused dispatch against the lean
(stacked) path, in the same run.

Times :meth:`EnsemblePredictor.predict` of ``uav_predict/models/default`` (its LSTM-MDN
members, K = 3 each, both experts) on one torch thread for 1, 10, 100 and 400 tracks of 8
observed points:

* ``old``: the fused dispatch (``lean=False``): batches of up to 32 tracks through the
  block-diagonal :class:`~uav_predict.ensemble_network.FusedMdnLstm`, larger ones member
  after member;
* ``lean``: :class:`~uav_predict.ensemble_network.StackedMdnLstm` (the default);
* ``matmul floor``: only the batched matrix products the lean path must do (embedding,
  input projection of all steps, 7 recurrent steps, the two head layers; same shapes, no
  nonlinearities, no decoding), i.e. what remains if everything else cost nothing.

The variants take turns: in each of ``--rounds`` rounds every (size, variant) pair is timed
over ``--calls`` calls after a warm-up, and the figure printed is the median over all calls
of all rounds; the ratio is the median of the per-round ratios. It also prints the largest
difference between the two paths' outputs, and an arithmetic bound: the floating-point
operations of the products divided by the best rate this core reaches on a large matrix
product (measured in the same run), the least time any float32 path of this model can
take. The machine is shared, so the load average is
printed; only figures of the same run are comparable.
Runs in about a minute: ``.venv/bin/python benchmarks/bench_inference.py``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from uav_predict.ensemble_network import StackedMdnLstm
from uav_predict.predictors.rnn_mdn import EnsemblePredictor, load_predictor

DEFAULT_MODEL = Path(__file__).resolve().parents[1] / 'uav_predict' / 'models' / 'default'
TARGET_MS = 1.5  # 100 tracks, one thread
SIZES = (1, 10, 100, 400)  # the 100 tracks of the target among them


def tracks(count: int, seed: int = 0) -> np.ndarray:
    """``[count, 8, 2]`` px: smooth flights of 1-8 px/frame anywhere in a 1920x1080 image."""
    rng = np.random.default_rng(seed)
    velocity = rng.normal(0.0, 3.0, (count, 1, 2)) + rng.normal(0.0, 0.3, (count, 8, 2))
    return rng.uniform([0, 0], [1920, 1080], (count, 1, 2)) + np.cumsum(velocity, axis=1)


def matmul_floor(network: StackedMdnLstm, count: int) -> Callable[[], None]:
    """The lean path's batched matrix products alone, for ``count`` tracks."""
    c = network.config
    M, T, F = network.members, c.observed, c.input_features
    rows = torch.randn(M, T * count, F)
    embedded = torch.randn(M, T * count, c.embedding_size)
    hidden = torch.randn(M, count, c.hidden_size)
    head = torch.randn(M, count, c.head_size)

    def run() -> None:
        with torch.inference_mode():
            torch.bmm(rows, network.embedding_weight)
            torch.bmm(embedded, network.input_weight)
            for _ in range(T - 1):
                torch.bmm(hidden, network.hidden_weight)
            torch.bmm(hidden, network.head_weight)
            torch.bmm(head, network.out_weight)

    return run


def forward_flops(network: StackedMdnLstm, count: int) -> int:
    """Floating-point operations of the lean path's matrix products for ``count`` tracks
    (2 per multiply-add; the nonlinearities and the decoding come on top)."""
    c = network.config
    M, T, F, E, H = (network.members, c.observed, c.input_features, c.embedding_size,
                     c.hidden_size)
    head, out = network.head_weight.shape[-1], network.out_weight.shape[-1]
    per_member = (T * count * F * E + T * count * E * 4 * H + (T - 1) * count * H * 4 * H
                  + count * H * head + count * head * out)
    return 2 * M * per_member


def sgemm_rate(size: int = 1024, calls: int = 20) -> float:
    """The best rate of one thread on a large square float32 matrix product, FLOP/s: what
    this core sustains at best (the model's small products run below it)."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    for _ in range(3):
        a @ b
    best = float('inf')
    for _ in range(calls):
        started = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - started)
    return 2 * size**3 / best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rounds', type=int, default=7)
    parser.add_argument('--calls', type=int, default=40, help='timed calls per round and pair')
    parser.add_argument('--sizes', type=lambda text: [int(n) for n in text.split(',')],
                        default=list(SIZES), help='batch sizes (default 1,10,100,400)')
    args = parser.parse_args()

    torch.set_num_threads(1)
    lean = load_predictor(DEFAULT_MODEL, num_threads=1)
    assert isinstance(lean, EnsemblePredictor) and lean.stacked is not None
    old = EnsemblePredictor(lean.members, lean=False, experts=lean.expert_groups,
                            expert_names=lean.expert_names)
    print(f'load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; torch '
          f'{torch.__version__}, {torch.get_num_threads()} thread; default model, '
          f'{len(lean.members)} members x K={lean.stacked.member_components}; '
          f'{args.rounds} rounds x {args.calls} calls per figure')

    sizes = args.sizes
    inputs = {n: tracks(n, seed=n) for n in sizes}
    for n, observed in inputs.items():
        a, b = old.predict(observed), lean.predict(observed)
        mean, cov = np.abs(a.mean_px - b.mean_px).max(), np.abs(a.cov_px2 - b.cov_px2).max()
        print(f'{n:4d} tracks: largest |old - lean|: mean {mean:.1e} px, cov {cov:.1e} px^2 '
              f'(cov up to {np.abs(a.cov_px2).max():.0f}), weight '
              f'{np.abs(a.weight - b.weight).max():.1e}')

    variants: dict[str, Callable[[int], Callable[[], None]]] = {
        'old': lambda n: lambda: old.predict(inputs[n]),
        'lean': lambda n: lambda: lean.predict(inputs[n]),
        'matmul floor': lambda n: matmul_floor(lean.stacked, n),
    }
    runs = {(name, n): make(n) for name, make in variants.items() for n in sizes}
    for run in runs.values():  # warm-up
        for _ in range(10):
            run()
    samples: dict[tuple[str, int], list[float]] = {key: [] for key in runs}
    ratios: dict[int, list[float]] = {n: [] for n in sizes}
    for _ in range(args.rounds):
        for n in sizes:
            medians = {}
            for name in variants:
                run, times = runs[name, n], []
                for _ in range(args.calls):
                    started = time.perf_counter()
                    run()
                    times.append(time.perf_counter() - started)
                samples[name, n].extend(times)
                medians[name] = statistics.median(times)
            ratios[n].append(medians['old'] / medians['lean'])

    print(f'{"tracks":>6} {"old ms":>8} {"lean ms":>8} {"old/lean":>8} {"matmul floor ms":>16}')
    for n in sizes:
        old_ms, lean_ms, floor_ms = (1e3 * statistics.median(samples[name, n])
                                     for name in variants)
        print(f'{n:6d} {old_ms:8.3f} {lean_ms:8.3f} {statistics.median(ratios[n]):8.2f} '
              f'{floor_ms:16.3f}')
    if 100 not in sizes:
        return
    lean_100 = 1e3 * statistics.median(samples['lean', 100])
    floor_100 = 1e3 * statistics.median(samples['matmul floor', 100])
    verdict = 'meets' if lean_100 <= TARGET_MS else 'does NOT meet'
    print(f'100 tracks, lean path: {lean_100:.3f} ms {verdict} the {TARGET_MS} ms target '
          f'(its matrix products alone: {floor_100:.3f} ms); load average now '
          f'{os.getloadavg()[0]:.1f}')
    flops, rate = forward_flops(lean.stacked, 100), sgemm_rate()
    print(f'arithmetic bound: the products for 100 tracks are {flops / 1e6:.0f} MFLOP; at the '
          f'best one-thread float32 rate of this core ({rate / 1e9:.0f} GFLOP/s, a 1024^2 '
          f'matrix product, same run) they need at least {1e3 * flops / rate:.2f} ms')


if __name__ == '__main__':
    main()
