"""Benchmark of the minimum-snap fast path against reference solves of the same problems.

For 7 and 50 waypoints (rest to rest, segment times from distance over a 1..8 m/s speed) it
prints the median time of the elimination fast path, of the full unreduced KKT system
(scipy.linalg.solve) and of qpsolvers + clarabel, and the largest position difference of the
references from the fast path. It also times ``plan_flat_trajectory`` (3-D min snap + yaw min
acceleration), the call the generator makes. Runs for a few seconds.

    .venv/bin/python benchmarks/bench_mst.py [--repeats N]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable

# One BLAS thread, as in the generator's workers: on 2 shared cores OpenBLAS threads spin
# against each other and made the 88x88 KKT solve 17x slower (set before numpy loads).
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np
from tqdm import tqdm

from uav_synth.mst.planning import plan_flat_trajectory
from uav_synth.mst.polynomial import PiecewisePolynomial
from uav_synth.mst.qp import solve_min_derivative
from uav_synth.mst.timing import allocate_segment_times
from uav_synth.mst.vertex import vertices_from_waypoints


def median_s(function: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def problem(m: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    waypoints = rng.uniform([-20, -20, 2], [20, 20, 30], (m, 3))
    times = allocate_segment_times(waypoints, float(rng.uniform(1.0, 8.0)))
    return waypoints, times, rng.uniform(-np.pi, np.pi, m)


def max_difference_m(a: PiecewisePolynomial, b: PiecewisePolynomial) -> float:
    t = np.linspace(0.0, a.duration_s, 5000)
    return float(np.abs(a.evaluate(t) - b.evaluate(t)).max())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeats', type=int, default=1000, help='fast-path repetitions')
    args = parser.parse_args()
    rng = np.random.default_rng(2021)
    print(f'OPENBLAS_NUM_THREADS={os.environ["OPENBLAS_NUM_THREADS"]}')
    print(f'{"waypoints":>9} {"method":<28} {"median":>11} {"vs fast":>8} {"max diff":>10}')
    for m in tqdm((7, 50), desc='problem sizes', leave=False):
        waypoints, times, yaw = problem(m, rng)
        vertices = vertices_from_waypoints(waypoints)
        fast = solve_min_derivative(vertices, times, method='elimination')
        kkt = solve_min_derivative(vertices, times, method='kkt')
        qp = solve_min_derivative(vertices, times, solver='clarabel')
        repeats = args.repeats if m < 20 else args.repeats // 4
        slow_repeats = 20 if m < 20 else 3
        t_fast = median_s(lambda v=vertices, t=times: solve_min_derivative(
            v, t, method='elimination'), repeats)
        t_plan = median_s(lambda w=waypoints, t=times, y=yaw: plan_flat_trajectory(
            w, t, yaw_rad=y), repeats)
        t_kkt = median_s(lambda v=vertices, t=times: solve_min_derivative(
            v, t, method='kkt'), slow_repeats)
        t_qp = median_s(lambda v=vertices, t=times: solve_min_derivative(
            v, t, solver='clarabel'), slow_repeats)
        rows = [('elimination (fast path, 3-D)', t_fast, None),
                ('plan_flat_trajectory (3-D+yaw)', t_plan, None),
                ('KKT full system (scipy)', t_kkt, max_difference_m(fast, kkt)),
                ('qpsolvers + clarabel', t_qp, max_difference_m(fast, qp))]
        for name, seconds, difference in rows:
            diff = '' if difference is None else f'{difference:.2e} m'
            print(f'{m:>9} {name:<30} {seconds * 1e6:>9.1f} us {seconds / t_fast:>7.1f}x '
                  f'{diff:>10}')
    budget_us = 200.0
    print(f'target: 7-waypoint 3-D+yaw solve under {budget_us:.0f} us median '
          '(5,000 trajectories/s on 2 cores with camera, sampling and checks on top)')


if __name__ == '__main__':
    main()
