"""Benchmark: the diversity analysis of anti_uav410/val (optionally with a synthetic dataset).

Prints (1) the wall time of each stage of ``uav-predict diversity`` on real data (read, cut
and align, learn prototypes, assign, statistics, figures) and the total against the 30 s
target, and (2) the prototype learner against a baseline measured in the same run on the same
aligned samples: scipy's Lloyd k-means (``scipy.cluster.vq.kmeans2``, k-means++ seeding), with
the quantisation error of both (lower is better).

Usage: ``.venv/bin/python benchmarks/bench_diversity.py [--data ../shared/data]
[--synthetic DATASET_DIR] [--prototypes 8]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.cluster.vq import kmeans2

from uav_predict.analysis.diversity import analyse, load_track_set
from uav_predict.analysis.prototypes import PrototypeConfig, fit_prototypes
from uav_predict.analysis.trajectory_stats import compute_statistics
from uav_predict.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[1]


def quantisation_error(x: np.ndarray, centres: np.ndarray) -> float:
    d2 = ((x[:, None, :] - centres[None]) ** 2).sum(axis=2)
    return float(d2.min(axis=1).mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--data', type=Path, default=ROOT.parent / 'shared' / 'data')
    parser.add_argument('--synthetic', type=Path, default=None,
                        help='a uav_synth dataset folder to compare with')
    parser.add_argument('--prototypes', type=int, default=8)
    args = parser.parse_args()
    val = args.data / 'anti_uav410' / 'val'
    config = PrototypeConfig(prototypes=args.prototypes)

    t0 = time.perf_counter()
    real = load_track_set(val)
    t1 = time.perf_counter()
    _, aligned = analyse(real.tracks, config)
    t2 = time.perf_counter()
    prototypes = fit_prototypes(aligned, config, rng=np.random.default_rng(0))
    t3 = time.perf_counter()
    prototypes.assign(aligned)
    t4 = time.perf_counter()
    compute_statistics(real.tracks)
    t5 = time.perf_counter()
    print(f'anti_uav410/val: {len(real.tracks)} tracks, {len(aligned)} sub-sequences')
    for name, seconds in (('read', t1 - t0), ('cut + align', t2 - t1),
                          (f'learn {config.prototypes} prototypes ({config.restarts} restarts)',
                           t3 - t2), ('assign', t4 - t3), ('statistics', t5 - t4)):
        print(f'  {name:<40s} {seconds:7.3f} s')

    x = aligned.points.reshape(len(aligned), -1)
    ours = quantisation_error(x, prototypes.points.reshape(prototypes.count, -1))
    t6 = time.perf_counter()
    centres, _ = kmeans2(x, config.prototypes, iter=50, minit='++', seed=0)
    t7 = time.perf_counter()
    print(f'  prototype learner (this project)         {t3 - t2:7.3f} s, quantisation error '
          f'{ours:.5f}')
    print(f'  baseline scipy kmeans2 (Lloyd, 50 iter)  {t7 - t6:7.3f} s, quantisation error '
          f'{quantisation_error(x, centres):.5f}')

    command = ['diversity', '--data', str(val), '--prototypes', str(args.prototypes)]
    if args.synthetic is not None:
        command = ['diversity', '--data', str(args.synthetic), '--data', str(val),
                   '--prototypes', str(args.prototypes)]
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        cli_main([*command, '--out', out])
        total = time.perf_counter() - start
    what = 'val + synthetic' if args.synthetic is not None else 'val'
    print(f'whole `uav-predict diversity` on {what}: {total:.2f} s wall (target: under ~30 s)')


if __name__ == '__main__':
    main()
