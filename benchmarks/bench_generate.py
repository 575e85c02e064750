"""Benchmark of the synthetic generator: accepted trajectories per second, and where time goes.

Prints, for the paper-default config:
- the baseline measured in the same run: ``plan_flat_trajectory`` alone on the same scenes
  (the solver floor; the generator cannot beat it per candidate);
- the share of one process's time in sampling, solve (plan + evaluation), projection and checks;
- end-to-end ``generate`` throughput in accepted trajectories/s with 1 and 2 workers, plus the
  acceptance rate. Target: >= 5,000 accepted/s with all cores.

Runs for a few seconds:

    .venv/bin/python benchmarks/bench_generate.py [--count N] [--candidates N]
"""

from __future__ import annotations

import argparse
import os
import time

# One BLAS thread per process, as in bench_mst.py (set before numpy loads).
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np
from tqdm import tqdm

from uav_synth.generator import SynthConfig, generate, generate_one
from uav_synth.optimization import plan_flat_trajectory
from uav_synth.scene import sample_scene
from uav_synth.timing import allocate_segment_times


def baseline_plan_rate(config: SynthConfig, candidates: int) -> float:
    """Candidates/s of the bare planning call on the generator's scenes."""
    scenes = []
    for i in range(candidates):
        rng = np.random.default_rng(np.random.SeedSequence([0, i]))
        scenes.append(sample_scene(rng, config.camera, config.trajectory))
    start = time.perf_counter()
    for scene in scenes:
        times = allocate_segment_times(scene.waypoints_world, scene.speed_mps)
        plan_flat_trajectory(scene.waypoints_world, times, yaw_rad=scene.yaw_rad)
    return candidates / (time.perf_counter() - start)


def stage_shares(config: SynthConfig, candidates: int) -> tuple[float, dict[str, float]]:
    timings: dict[str, float] = {}
    start = time.perf_counter()
    for i in tqdm(range(candidates), desc='stages', unit='cand', leave=False):
        generate_one(config, 0, i, timings=timings)
    total = time.perf_counter() - start
    return candidates / total, {k: v / total for k, v in timings.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--count', type=int, default=400, help='accepted per throughput run')
    parser.add_argument('--candidates', type=int, default=600, help='candidates per profile')
    args = parser.parse_args()
    config = SynthConfig()
    generate(config, 10, 99)  # warm caches (solver templates, imports)

    plan_rate = baseline_plan_rate(config, args.candidates)
    cand_rate, shares = stage_shares(config, args.candidates)
    print(f'baseline plan_flat_trajectory alone: {plan_rate:8.0f} candidates/s (1 process)')
    print(f'generate_one end to end:             {cand_rate:8.0f} candidates/s (1 process)')
    print('share of generate_one time: ' + ', '.join(
        f'{k} {100 * v:.0f}%' for k, v in sorted(shares.items(), key=lambda kv: -kv[1])))
    for workers in (1, 2):
        start = time.perf_counter()
        result = generate(config, args.count, 0, workers=workers)
        elapsed = time.perf_counter() - start
        print(f'generate --workers {workers}: {args.count / elapsed:8.0f} accepted/s '
              f'({result.candidates / elapsed:.0f} candidates/s, acceptance '
              f'{args.count / result.candidates:.0%}, {elapsed:.2f} s)')
    print(f'target: >= 5000 accepted/s with all cores ({os.cpu_count()} here)')


if __name__ == '__main__':
    main()
