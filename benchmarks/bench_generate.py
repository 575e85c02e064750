"""Benchmark of the synthetic generator: accepted trajectories per second, and where time goes.

Prints, for the paper preset (config/paper/synth.yaml) unless ``--config`` says otherwise, in
one run (so all see the same machine load):
- the pipeline (``generate_batch``, what ``generate`` uses) in one process, with its share of
  time in sampling, solve (plan + frame evaluation), flight, projection and checks;
- ``generate`` throughput in accepted trajectories/s with 1 and 2 workers, plus the
  acceptance rate, and the time to write the dataset;
- the load average, since other jobs share the cores.

Runs for a few seconds:

    .venv/bin/python benchmarks/bench_generate.py [--count N] [--candidates N] [--config F]
"""

from __future__ import annotations

import argparse
import os
import time

# One BLAS thread per process, as in bench_mst.py (set before numpy loads).
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import tempfile
from pathlib import Path

from uav_common.configuration import load_yaml, to_mapping
from uav_synth.dataset import write_dataset
from uav_synth.pipeline import CHUNK_SIZE, Rejection, SynthConfig, generate, generate_batch

PAPER = Path(__file__).resolve().parents[1] / 'config' / 'paper' / 'synth.yaml'


def _shares(timings: dict[str, float], total: float) -> str:
    return ', '.join(f'{k} {100 * v / total:.0f}%'
                     for k, v in sorted(timings.items(), key=lambda kv: -kv[1]))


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
    parser.add_argument('--config', type=Path, default=PAPER, help='generator config YAML')
    args = parser.parse_args()
    config = load_yaml(SynthConfig, args.config)
    generate(config, 10, 99)  # warm caches (solver templates, imports)
    print(f'load average before: {os.getloadavg()[0]:.2f} ({os.cpu_count()} cores)')

    rate, accept, split = batched_rate(config, args.candidates)
    print(f'pipeline: {rate:8.0f} candidates/s = {rate * accept:6.0f} accepted/s '
          f'(1 process); {split}')
    for workers in (1, 2):
        start = time.perf_counter()
        result = generate(config, args.count, 0, workers=workers)
        elapsed = time.perf_counter() - start
        print(f'generate --workers {workers}: {args.count / elapsed:8.0f} accepted/s '
              f'({result.candidates / elapsed:.0f} candidates/s, acceptance '
              f'{args.count / result.candidates:.0%}, {elapsed:.2f} s, load '
              f'{os.getloadavg()[0]:.2f})')
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        write_dataset(Path(tmp) / 'data', result.records, to_mapping(config),
                      metadata=result.metadata(0))
        print(f'write_dataset: {time.perf_counter() - start:.2f} s for {args.count} tracks')


if __name__ == '__main__':
    main()
