"""Benchmark of the minimum-snap fast path against reference solves of the same problems.

For 7 and 50 waypoints (rest to rest, segment times from distance over a 1..8 m/s speed) it
prints the median time of the elimination fast path, of the full unreduced KKT system
(scipy.linalg.solve) and of qpsolvers + clarabel, and the largest position difference of the
references from the fast path. It also times ``plan_flat_trajectory`` (3-D min snap + yaw min
acceleration) and, in a last row, ``plan_flat_trajectories`` (the call the generator makes)
in problems/s for batches of 256 problems of 3..7 waypoints, against a frozen copy of the
batched elimination in a batch-first array layout (the baseline), timed interleaved in
the same run and checked bit for bit against it. Runs for a few seconds.

    .venv/bin/python benchmarks/bench_mst.py [--repeats N]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable
from typing import Any

# One BLAS thread, as in the generator's workers: on 2 shared cores OpenBLAS threads spin
# against each other and made the 88x88 KKT solve 17x slower (set before numpy loads).
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from uav_synth.mst.elimination import _richter_unit_matrices
from uav_synth.mst.planning import (
    BoundaryCondition,
    FlatTrajectoryBatch,
    _position_pattern,
    _yaw_pattern,
    plan_flat_trajectories,
    plan_flat_trajectory,
)
from uav_synth.mst.polynomial import PiecewisePolynomial
from uav_synth.mst.qp import solve_min_derivative
from uav_synth.mst.timing import allocate_segment_times
from uav_synth.mst.vertex import vertices_from_waypoints

BATCH = 256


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


# ---------------------------------------------------------------------------------------------
# Frozen copy of the batched elimination, batch-first layout (the baseline)


def _frozen_template(segments: int, k: int, fixed: NDArray[np.bool_]) -> dict[str, object]:
    nv = (segments + 1) * k
    flat_fixed = fixed.reshape(-1)
    order = np.concatenate((np.flatnonzero(~flat_fixed), np.flatnonzero(flat_fixed)))
    inverse = np.empty(nv, dtype=np.intp)
    inverse[order] = np.arange(nv)
    base = np.arange(segments)[:, None] * k
    segment_vars = np.concatenate((base + np.arange(k), base + k + np.arange(k)), axis=1)
    permuted = inverse[segment_vars]
    fixed_vars = order[int((~flat_fixed).sum()):]
    r = np.tile(np.arange(k), 2).astype(np.float64)
    return {'free_count': int((~flat_fixed).sum()), 'inverse': inverse,
            'target': (permuted[:, :, None] * nv + permuted[:, None, :]).reshape(-1),
            'segment_vars': segment_vars, 'fixed_vertex': fixed_vars // k,
            'fixed_order': fixed_vars % k, 'cost_exponent': r + 0.5 - k, 'time_exponent': r}


_FROZEN_TEMPLATES: dict[tuple[int, int, bytes], dict[str, object]] = {}


def _frozen_product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = a[..., :, 0, None] * b[..., 0, None, :]
    for j in range(1, a.shape[-1]):
        out += a[..., :, j, None] * b[..., j, None, :]
    return out


def _frozen_solve(fixed: np.ndarray, values: np.ndarray, times: np.ndarray, k: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    count, segments = times.shape
    key = (segments, k, np.ascontiguousarray(fixed).tobytes())
    if key not in _FROZEN_TEMPLATES:
        _FROZEN_TEMPLATES[key] = _frozen_template(segments, k, np.ascontiguousarray(fixed))
    t: Any = _FROZEN_TEMPLATES[key]
    M, H_unit = _richter_unit_matrices(k, k)
    nv, nf = (segments + 1) * k, t['free_count']
    s = times[:, :, None] ** t['cost_exponent']
    H_all = H_unit * (s[:, :, :, None] * s[:, :, None, :])
    target = (np.arange(count)[:, None] * (nv * nv) + t['target']).reshape(-1)
    H = np.bincount(target, H_all.reshape(-1), minlength=count * nv * nv).reshape(
        count, nv, nv)
    d_fixed = values[:, t['fixed_vertex'], t['fixed_order']]
    solved = np.ones(count, dtype=bool)
    H_pp = H[:, :nf, :nf]
    rhs = -_frozen_product(H[:, :nf, nf:], d_fixed)
    w = 1.0 / np.sqrt(np.diagonal(H_pp, axis1=1, axis2=2))
    scaled = H_pp * w[:, :, None] * w[:, None, :]
    b = rhs * w[:, :, None]
    np.linalg.cholesky(scaled)  # the benchmark's problems are all positive definite
    y = np.linalg.solve(scaled, b)
    solved &= np.isfinite(y).all(axis=(1, 2))
    d = np.concatenate((y * w[:, :, None], d_fixed), axis=1)[:, t['inverse']]
    d_segment = d[:, t['segment_vars']]
    d_segment *= (times[:, :, None] ** t['time_exponent'])[:, :, :, None]
    return _frozen_product(M, d_segment), solved


def frozen_plan(waypoints: np.ndarray, times: np.ndarray, yaw: np.ndarray
                ) -> FlatTrajectoryBatch:
    """plan_flat_trajectories (rest to rest, with yaw) on the frozen elimination."""
    rest = BoundaryCondition.rest()
    fixed, values = _position_pattern(waypoints, rest, rest, 4)
    position, solved = _frozen_solve(fixed, values, times, 4)
    yaw_fixed, yaw_values = _yaw_pattern(yaw, rest, rest, 2)
    yaw_coefficients, yaw_solved = _frozen_solve(yaw_fixed, yaw_values, times, 2)
    return FlatTrajectoryBatch(position, yaw_coefficients, times, solved & yaw_solved)


def batched_planning_row(rng: np.random.Generator, repeats: int) -> None:
    """problems/s of the batched planner, frozen baseline and current, interleaved."""
    batches = []
    for m in range(3, 8):
        waypoints = rng.uniform([-20, -20, 2], [20, 20, 30], (BATCH, m, 3))
        distance = np.linalg.norm(np.diff(waypoints, axis=1), axis=2)
        times = distance / rng.uniform(1.0, 8.0, (BATCH, 1))
        batches.append((waypoints, times, rng.uniform(-np.pi, np.pi, (BATCH, m))))
    for w, t, y in batches:
        old, new = frozen_plan(w, t, y), plan_flat_trajectories(w, t, yaw_rad=y)
        for a, b in ((old.position_coefficients, new.position_coefficients),
                     (old.yaw_coefficients, new.yaw_coefficients)):
            if a.tobytes() != b.tobytes():
                msg = 'the batched planner no longer equals the frozen baseline bit for bit'
                raise SystemExit(msg)
    seconds: dict[str, list[float]] = {'frozen': [], 'current': []}
    for _ in range(repeats):
        for name, plan in (('frozen', frozen_plan), ('current', plan_flat_trajectories)):
            start = time.perf_counter()
            for w, t, y in batches:
                plan(w, t, yaw_rad=y) if plan is plan_flat_trajectories else plan(w, t, y)
            seconds[name].append(time.perf_counter() - start)
    problems = BATCH * len(batches)
    rate = {name: problems / statistics.median(v) for name, v in seconds.items()}
    print(f'batched planning, B = {BATCH}, 3..7 waypoints, 3-D + yaw (bit-identical): '
          f'frozen {rate["frozen"]:,.0f} problems/s, current {rate["current"]:,.0f} '
          f'problems/s ({rate["current"] / rate["frozen"]:.2f}x)')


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
    batched_planning_row(rng, max(5, args.repeats // 50))
    print('target: a 3-D+yaw plan under 200 us per problem in the batched planner '
          '(5,000 trajectories/s on 2 cores with camera, sampling and checks on top)')


if __name__ == '__main__':
    main()
