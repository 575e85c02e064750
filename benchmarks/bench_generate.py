"""Benchmark of the synthetic generator: accepted trajectories per second, and where time goes.

Prints, for the paper-default config, in one run (so both see the same machine load):
- the old per-candidate path (``generate_one_reference``: one solve, one projection per
  candidate) and the batched path (``generate_batch``, what ``generate`` uses) in one process,
  each with its share of time in sampling, solve (plan + evaluation), projection and checks;
- end-to-end ``generate`` throughput in accepted trajectories/s with 1 and 2 workers, plus the
  acceptance rate, and the old path's equivalent (per-candidate rate x acceptance);
- the load average, since other jobs share the cores. Target: >= 5,000 accepted/s with all
  cores.

Runs for a few seconds:

    .venv/bin/python benchmarks/bench_generate.py [--count N] [--candidates N]
"""

from __future__ import annotations

import argparse
import os
import time

# One BLAS thread per process, as in bench_mst.py (set before numpy loads).
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

from tqdm import tqdm

from uav_synth.generator import (
    CHUNK_SIZE,
    Rejection,
    SynthConfig,
    generate,
    generate_batch,
    generate_one_reference,
)


def _shares(timings: dict[str, float], total: float) -> str:
    return ', '.join(f'{k} {100 * v / total:.0f}%'
                     for k, v in sorted(timings.items(), key=lambda kv: -kv[1]))


def reference_rate(config: SynthConfig, candidates: int) -> tuple[float, float, str]:
    """(candidates/s, acceptance, time split) of the per-candidate path, one process."""
    timings: dict[str, float] = {}
    accepted = 0
    start = time.perf_counter()
    for i in tqdm(range(candidates), desc='per-candidate', unit='cand', leave=False):
        accepted += not isinstance(generate_one_reference(config, 0, i, timings=timings),
                                   Rejection)
    total = time.perf_counter() - start
    return candidates / total, accepted / candidates, _shares(timings, total)


def batched_rate(config: SynthConfig, candidates: int) -> tuple[float, float, str]:
    """(candidates/s, acceptance, time split) of the batched path, one process."""
    timings: dict[str, float] = {}
    accepted = 0
    start = time.perf_counter()
    for first in range(0, candidates, CHUNK_SIZE):
        chunk = range(first, min(first + CHUNK_SIZE, candidates))
        accepted += sum(not isinstance(r, Rejection)
                        for r in generate_batch(config, 0, chunk, timings=timings))
    total = time.perf_counter() - start
    return candidates / total, accepted / candidates, _shares(timings, total)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--count', type=int, default=4000, help='accepted per throughput run')
    parser.add_argument('--candidates', type=int, default=2048,
                        help='candidates per single-process profile')
    args = parser.parse_args()
    config = SynthConfig()
    generate(config, 10, 99)  # warm caches (solver templates, imports)
    print(f'load average before: {os.getloadavg()[0]:.2f} ({os.cpu_count()} cores)')

    old_rate, old_accept, old_split = reference_rate(config, args.candidates // 4)
    new_rate, new_accept, new_split = batched_rate(config, args.candidates)
    print(f'old per-candidate path: {old_rate:8.0f} candidates/s = '
          f'{old_rate * old_accept:6.0f} accepted/s (1 process); {old_split}')
    print(f'batched path:           {new_rate:8.0f} candidates/s = '
          f'{new_rate * new_accept:6.0f} accepted/s (1 process); {new_split}')
    for workers in (1, 2):
        start = time.perf_counter()
        result = generate(config, args.count, 0, workers=workers)
        elapsed = time.perf_counter() - start
        print(f'generate --workers {workers}: {args.count / elapsed:8.0f} accepted/s '
              f'({result.candidates / elapsed:.0f} candidates/s, acceptance '
              f'{args.count / result.candidates:.0%}, {elapsed:.2f} s, load '
              f'{os.getloadavg()[0]:.2f})')
    print(f'target: >= 5000 accepted/s with all cores ({os.cpu_count()} here)')


if __name__ == '__main__':
    main()
