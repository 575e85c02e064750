"""Benchmark of the synthetic generator: accepted trajectories per second, and where time goes.

Prints, for the paper preset (config/paper/synth.yaml) unless ``--config`` says otherwise, in
one run (so all see the same machine load):
- the pipeline (``run_batch``, what ``generate``'s workers run) in one process, with its share
  of time per stage (draw: the per-candidate random draws; sample: scene geometry; plan: the
  minimum-snap solves; view: the sparse first visibility pass; solve: sampling every frame;
  flight; projection; checks: the checks and the records' arrays), and the same pipeline
  without the sparse pass (every frame sampled first: the baseline of that optimisation);
- ``generate`` throughput in accepted trajectories/s with 1 and 2 workers, and the time to
  write the dataset;
- the end-to-end command ``uav-synth generate --count N --workers 2`` (start-up, generation,
  writing), its import time alone, and the load average, since other jobs share the cores.

Runs for about half a minute:

    .venv/bin/python benchmarks/bench_generate.py [--count N] [--candidates N] [--config F]
"""

from __future__ import annotations

import argparse
import os
import time

# One BLAS thread per process, as in bench_mst.py (set before numpy loads).
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import subprocess
import sys
import tempfile
from pathlib import Path

import uav_synth.pipeline.batch as pipeline_batch
from uav_common.configuration import load_yaml, to_mapping
from uav_synth.dataset import write_dataset
from uav_synth.pipeline import CHUNK_SIZE, Rejection, SynthConfig, generate

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'paper' / 'synth.yaml'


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
        outcomes, _ = pipeline_batch.run_batch(config, 0, chunk, timings)
        accepted += sum(not isinstance(o, Rejection) for o in outcomes)
    total = time.perf_counter() - start
    return candidates / total, accepted / candidates, _shares(timings, total)


def end_to_end(config_path: Path, count: int) -> tuple[float, float]:
    """(seconds of ``uav-synth generate --workers 2``, seconds of its imports alone)."""
    command = [sys.executable, '-m', 'uav_synth.cli', 'generate', '--count', str(count),
               '--seed', '7', '--workers', '2', '--config', str(config_path), '--no-progress']
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        subprocess.run([*command, '--out', str(Path(tmp) / 'data')], check=True,
                       stdout=subprocess.DEVNULL)
        elapsed = time.perf_counter() - start
    start = time.perf_counter()
    subprocess.run([sys.executable, '-c', 'import uav_synth.cli, uav_synth.commands.generate'],
                   check=True)
    return elapsed, time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--count', type=int, default=4000, help='accepted per throughput run')
    parser.add_argument('--end-to-end-count', type=int, default=10_000,
                        help='accepted of the end-to-end command')
    parser.add_argument('--candidates', type=int, default=8192,
                        help='candidates per single-process profile')
    parser.add_argument('--config', type=Path, default=PAPER, help='generator config YAML')
    args = parser.parse_args()
    config = load_yaml(SynthConfig, args.config)
    generate(config, 10, 99)  # warm caches (solver templates, imports)
    print(f'load average before: {os.getloadavg()[0]:.2f} ({os.cpu_count()} cores)')

    rate, accept, split = batched_rate(config, args.candidates)
    print(f'pipeline: {rate:8.0f} candidates/s = {rate * accept:6.0f} accepted/s '
          f'(1 process); {split}')
    sparse_every = pipeline_batch.VIEW_SAMPLE_EVERY
    pipeline_batch.VIEW_SAMPLE_EVERY = 1  # the first pass samples every frame: no saving
    try:
        full_rate, _, _ = batched_rate(config, args.candidates)
    finally:
        pipeline_batch.VIEW_SAMPLE_EVERY = sparse_every
    print(f'pipeline without the sparse view pass: {full_rate:8.0f} candidates/s '
          f'(the pass: {rate / full_rate:.2f}x)')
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
    elapsed, imports = end_to_end(args.config, args.end_to_end_count)
    print(f'uav-synth generate --count {args.end_to_end_count} --workers 2: '
          f'{args.end_to_end_count / elapsed:8.0f} accepted/s end to end ({elapsed:.2f} s, of '
          f'which {imports:.2f} s start-up and imports; load {os.getloadavg()[0]:.2f})')


if __name__ == '__main__':
    main()
