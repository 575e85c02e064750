"""Property tests of the minimum-derivative solvers (as mav_trajectory_generation tests them).

Every check names the failing vertex and derivative. The constraint operator used for the
perturbation test is rebuilt here from evaluations of the polynomial, independently of the
constraint matrices inside uav_synth.mst.qp.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from scipy import integrate

from uav_common.errors import ConfigError
from uav_synth.errors import InfeasibleError, SolverError
from uav_synth.mst import qp
from uav_synth.mst.derivatives import Derivative
from uav_synth.mst.planning import (
    BoundaryCondition,
    plan_flat_trajectories,
    plan_flat_trajectory,
)
from uav_synth.mst.polynomial import PiecewisePolynomial
from uav_synth.mst.problem import Corridor, DerivativeBounds, load_problem
from uav_synth.mst.qp import solve_min_derivative
from uav_synth.mst.vertex import Vertex, vertices_from_waypoints

SNAP = Derivative.SNAP


def random_problem(seed: int, m: int, times: str | float = 'moderate'
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Waypoints [m, 3] m in a 20 m box and segment times [m-1] s."""
    rng = np.random.default_rng(seed)
    waypoints = rng.uniform(-10.0, 10.0, (m, 3))
    if times == 'moderate':
        segment_times = rng.uniform(0.5, 4.0, m - 1)
    elif times == 'mixed':  # log-uniform over 0.1 .. 30 s in one problem
        segment_times = np.exp(rng.uniform(np.log(0.1), np.log(30.0), m - 1))
    else:
        segment_times = np.full(m - 1, float(times))
    return waypoints, segment_times


def jumps(poly: PiecewisePolynomial, order: int) -> tuple[np.ndarray, np.ndarray]:
    """(|jump| [S-1, D], scale [S-1, 1]) of derivative ``order`` at the inner vertices."""
    left, right = poly.at_vertices(order)
    left, right = left[1:-1], right[1:-1]
    scale = np.maximum(np.abs(left), np.abs(right)).max(axis=1, keepdims=True)
    return np.abs(left - right), scale


def assert_continuous(poly: PiecewisePolynomial, orders: range | list[int], rtol: float,
                      what: str = '') -> None:
    # Relative to the largest derivative of that order anywhere, so a jump is judged against
    # the size of the quantity, not against values that happen to be ~0 at one vertex.
    for order in orders:
        jump, scale = jumps(poly, order)
        reference = scale.max()
        worst = np.unravel_index(np.argmax(jump), jump.shape)
        assert jump[worst] <= rtol * reference, (
            f'{what}derivative {order} ({Derivative(order).name}) jumps by {jump[worst]:.3g} '
            f'at inner vertex {worst[0] + 1}, dimension {worst[1]} (scale {reference:.3g})')


def assert_hits(poly: PiecewisePolynomial, vertices: list[Vertex], atol: float) -> None:
    for v, vertex in enumerate(vertices):
        t = poly.breakpoints_s[v]
        for order, value in vertex.constraints.items():
            got = poly.evaluate([t], order)[0]
            # Relative to the size of that derivative along the trajectory (a rest jerk of 0
            # is compared with jerks of 1e4 m/s^3 on 0.1 s segments).
            size = np.abs(poly.evaluate(poly.breakpoints_s, order)).max()
            tol = atol * max(1.0, np.abs(value).max(), size)
            assert np.abs(got - value).max() <= tol, (
                f'vertex {v} derivative {order} ({Derivative(order).name}): {got} != {value}')


# ---------------------------------------------------------------------------------------------
# Waypoints, boundary conditions, continuity


@pytest.mark.parametrize('method', ['elimination', 'kkt', 'qp'])
def test_waypoints_rest_and_continuity_up_to_snap(method: str) -> None:
    waypoints, times = random_problem(1, 7)
    vertices = vertices_from_waypoints(waypoints)
    poly = solve_min_derivative(vertices, times, method=method)
    assert poly.coefficients.shape == (6, 8, 3)
    assert_hits(poly, vertices, atol=1e-9)
    assert_continuous(poly, range(SNAP + 1), rtol=1e-8, what=f'{method}: ')


@pytest.mark.parametrize(('m', 'times'), [(7, 'moderate'), (55, 0.1), (55, 30.0),
                                          (55, 'moderate')])
@pytest.mark.parametrize('method', ['elimination', 'kkt'])
def test_unenforced_crackle_and_pop_are_continuous_at_the_optimum(m: int, times: str | float,
                                                                   method: str) -> None:
    # Degree 7 with continuity enforced only up to snap: derivatives 5 and 6 are continuous
    # only at the exact optimum (natural conditions). An ill-conditioned solve breaks this.
    waypoints, segment_times = random_problem(2, m, times)
    poly = solve_min_derivative(vertices_from_waypoints(waypoints), segment_times,
                                method=method)
    assert_hits(poly, vertices_from_waypoints(waypoints), atol=1e-9)
    assert_continuous(poly, [5, 6], rtol=1e-6, what=f'{method}, {m} waypoints, T={times}: ')
    # ... and derivative 7 is not: the test can fail.
    jump, scale = jumps(poly, 7)
    assert jump.max() > 1e-3 * scale.max()


def test_extreme_mixed_segment_times_still_hit_and_agree_in_cost() -> None:
    waypoints, times = random_problem(3, 60, 'mixed')
    vertices = vertices_from_waypoints(waypoints)
    fast = solve_min_derivative(vertices, times, method='elimination')
    reference = solve_min_derivative(vertices, times, method='kkt')
    assert_hits(fast, vertices, atol=1e-9)
    assert_hits(reference, vertices, atol=1e-7)
    assert_continuous(reference, range(SNAP + 1), rtol=1e-6, what='kkt mixed: ')
    # Segment weights T^-7 span 1e17 here: the two solves agree to ~1e-8, BLAS-dependent.
    assert fast.derivative_cost(SNAP) == pytest.approx(reference.derivative_cost(SNAP),
                                                       rel=1e-6)


def test_moving_start_and_free_end() -> None:
    waypoints, times = random_problem(4, 5)
    start = BoundaryCondition.moving((3.0, -1.0, 0.5), acceleration_mps2=(0.0, 0.0, 1.0))
    trajectory = plan_flat_trajectory(waypoints, times, start=start,
                                      end=BoundaryCondition.free())
    position = trajectory.position
    np.testing.assert_allclose(position.evaluate([0.0], 1)[0], [3.0, -1.0, 0.5], atol=1e-9)
    np.testing.assert_allclose(position.evaluate([0.0], 2)[0], [0.0, 0.0, 1.0], atol=1e-9)
    # Free end derivatives r = 1..3 obey the natural conditions: derivative 7 - r is zero.
    end = position.duration_s
    for order in (4, 5, 6):
        value = position.evaluate([end], order)[0]
        scale = np.abs(position.evaluate(position.breakpoints_s, order)).max()
        assert np.abs(value).max() <= 1e-7 * scale, f'end vertex derivative {order}: {value}'
    # The velocity at the end is left to the optimiser, so it is not zero.
    assert np.abs(position.evaluate([end], 1)).max() > 1e-3


def test_inner_fixed_derivatives_use_the_reference_solver() -> None:
    waypoints, times = random_problem(5, 6)
    vertices = vertices_from_waypoints(waypoints)
    vertices[2] = vertices[2].with_constraint(Derivative.VELOCITY, [1.0, 2.0, 0.0])
    vertices[3] = vertices[3].with_constraint(Derivative.JERK, [0.0, 0.0, 5.0])
    poly = solve_min_derivative(vertices, times)  # auto: KKT (not elimination)
    assert_hits(poly, vertices, atol=1e-9)
    assert_continuous(poly, range(SNAP + 1), rtol=1e-8)
    with pytest.raises(ConfigError, match='elimination'):
        solve_min_derivative(vertices, times, method='elimination')
    qp = solve_min_derivative(vertices, times, solver='clarabel')
    np.testing.assert_allclose(qp.coefficients, poly.coefficients, atol=1e-6)


def test_yaw_is_a_min_acceleration_clamped_spline_and_unwrapped() -> None:
    waypoints, times = random_problem(6, 5)
    yaw = np.array([3.0, -3.0, 2.9, 0.0, -1.0])  # 3.0 -> -3.0 is a 0.28 rad turn
    trajectory = plan_flat_trajectory(waypoints, times, yaw_rad=yaw)
    poly = trajectory.yaw
    assert poly.degree == 3 and poly.dimension == 1
    at = poly.evaluate(poly.breakpoints_s)[:, 0]
    np.testing.assert_allclose(np.angle(np.exp(1j * (at - yaw))), 0.0, atol=1e-9)
    assert abs(at[1] - at[0]) < 0.3, 'yaw was not unwrapped'
    np.testing.assert_allclose(poly.evaluate([0.0, poly.duration_s], 1), 0.0, atol=1e-9)
    assert_continuous(poly, range(3), rtol=1e-9, what='yaw: ')
    reference = solve_min_derivative([Vertex.fixed([a], rest=i in (0, 4), rest_up_to=1)
                                      for i, a in enumerate(np.unwrap(yaw))], times,
                                     cost_derivative=Derivative.ACCELERATION, degree=5,
                                     method='kkt')
    # A higher degree cannot do better: the min-acceleration optimum is cubic.
    assert reference.derivative_cost(2) == pytest.approx(poly.derivative_cost(2), rel=1e-8)


def boundary_vertices(waypoints: np.ndarray, start: BoundaryCondition,
                      end: BoundaryCondition) -> list[Vertex]:
    """The position vertices plan_flat_trajectory poses, built independently of it."""
    vertices = [Vertex.fixed(p) for p in waypoints]
    for index, condition in ((0, start), (len(vertices) - 1, end)):
        for order, value in condition.position_constraints().items():
            vertices[index] = vertices[index].with_constraint(order, value)
    return vertices


BOUNDARY_CASES = {
    'rest': (BoundaryCondition.rest(), BoundaryCondition.rest()),
    'free': (BoundaryCondition.free(), BoundaryCondition.free()),
    'moving-free': (BoundaryCondition.moving((3.0, -1.0, 0.5)), BoundaryCondition.free()),
    'moving-moving': (BoundaryCondition.moving((0.0, 2.0, -1.0), yaw_rate_radps=0.3),
                      BoundaryCondition.moving((1.5, 0.0, 0.0))),
}


@pytest.mark.parametrize('case', sorted(BOUNDARY_CASES))
@pytest.mark.parametrize('m', [5, 8])  # free ends: a cubic cannot pass >= 5 waypoints
def test_plan_flat_trajectory_agrees_with_the_reference_paths(case: str, m: int) -> None:
    # The equality-only planner is the B = 1 call of plan_flat_trajectories; it must meet
    # its vertices and agree with the KKT reference and clarabel, position and yaw.
    start, end = BOUNDARY_CASES[case]
    waypoints, times = random_problem(7, m)
    yaw = np.random.default_rng(m).uniform(-3.0, 3.0, m)
    trajectory = plan_flat_trajectory(waypoints, times, yaw_rad=yaw, start=start, end=end)
    vertices = boundary_vertices(waypoints, start, end)
    assert_hits(trajectory.position, vertices, atol=1e-9)
    assert_continuous(trajectory.position, range(SNAP + 1), rtol=1e-8, what=f'{case}: ')
    kkt = solve_min_derivative(vertices, times, method='kkt')
    qp = plan_flat_trajectory(waypoints, times, yaw_rad=yaw, start=start, end=end,
                              solver='clarabel')  # the general path
    t = np.linspace(0.0, trajectory.duration_s, 500)
    scale = np.abs(waypoints).max()
    for name, other, atol in (('kkt', kkt, 1e-9), ('clarabel', qp.position, 1e-6)):
        difference = np.abs(trajectory.position.evaluate(t) - other.evaluate(t)).max()
        assert difference <= atol * scale, f'{case}: planner vs {name}: {difference:.3g} m'
    yaw_vertices = [Vertex.fixed([a]) for a in np.unwrap(yaw)]
    for index, condition in ((0, start), (m - 1, end)):
        if condition.yaw_rate_radps is not None:
            yaw_vertices[index] = yaw_vertices[index].with_constraint(
                Derivative.VELOCITY, [condition.yaw_rate_radps])
    yaw_kkt = solve_min_derivative(yaw_vertices, times, cost_derivative=Derivative.ACCELERATION,
                                   degree=3, method='kkt')
    np.testing.assert_allclose(trajectory.yaw.evaluate(t), yaw_kkt.evaluate(t), atol=1e-9)
    np.testing.assert_allclose(qp.yaw.evaluate(t), yaw_kkt.evaluate(t), atol=1e-9)


def test_a_batch_member_equals_its_own_plan_bit_for_bit() -> None:
    # A problem's numbers do not depend on the rest of the batch (the generator's bytes rely
    # on it): member i of a batch is plan_flat_trajectory of problem i, to the last bit.
    problems = [random_problem(20 + i, 5) for i in range(6)]
    waypoints = np.stack([w for w, _ in problems])
    times = np.stack([t for _, t in problems])
    yaw = np.random.default_rng(3).uniform(-3.0, 3.0, (6, 5))
    start, end = BoundaryCondition.moving((1.0, 0.0, 0.0)), BoundaryCondition.free()
    velocities = np.random.default_rng(4).normal(size=(6, 3))
    batch = plan_flat_trajectories(waypoints, times, yaw_rad=yaw, start=start, end=end,
                                   start_velocity_mps=velocities)
    assert batch.solved.all()
    for i in range(6):
        single = plan_flat_trajectory(
            waypoints[i], times[i], yaw_rad=yaw[i], end=end,
            start=BoundaryCondition.moving(velocities[i]))
        member = batch.trajectory(i)
        np.testing.assert_array_equal(member.position.coefficients, single.position.coefficients)
        np.testing.assert_array_equal(member.yaw.coefficients, single.yaw.coefficients)


def test_unsolved_batch_members_are_flagged_and_the_planner_raises() -> None:
    # Two waypoints with free ends: every cubic through them has zero snap.
    waypoints = np.array([[[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]], [[0.0, 0.0, 0.0], [1.0, 0, 0]]])
    free = BoundaryCondition.free()
    batch = plan_flat_trajectories(waypoints, [[1.0], [1.0]], start=free, end=free)
    assert not batch.solved.any()
    assert np.isnan(batch.position_coefficients).all()
    rest = plan_flat_trajectories(waypoints, [[1.0], [2.0]])
    assert rest.solved.all()
    with pytest.raises(ConfigError, match='under-determined'):
        plan_flat_trajectory(waypoints[0], [1.0], start=free, end=free)


def test_plan_flat_trajectory_without_yaw_plans_yaw_zero() -> None:
    waypoints, times = random_problem(7, 7)
    trajectory = plan_flat_trajectory(waypoints, times)
    assert trajectory.duration_s == pytest.approx(times.sum())
    assert trajectory.yaw.coefficients.shape == (6, 4, 1)
    np.testing.assert_array_equal(trajectory.yaw.coefficients, 0.0)


# ---------------------------------------------------------------------------------------------
# Optimality


def test_cost_equals_numeric_integral() -> None:
    waypoints, times = random_problem(8, 5)
    poly = solve_min_derivative(vertices_from_waypoints(waypoints), times)
    total = 0.0
    for i in range(poly.segment_count):
        value, _ = integrate.quad(lambda t: float(np.sum(poly.evaluate([t], SNAP) ** 2)),
                                  poly.breakpoints_s[i], poly.breakpoints_s[i + 1],
                                  epsabs=0, epsrel=1e-11, limit=200)
        total += value
    assert poly.derivative_cost(SNAP) == pytest.approx(total, rel=1e-8)


def constraint_operator(poly: PiecewisePolynomial, vertices: list[Vertex],
                        continuity: int) -> np.ndarray:
    """Matrix L [rows, S*(n+1)] of the constraints of one dimension, built by evaluation.

    Rows: every fixed derivative of every vertex (from its neighbouring segments) and every
    jump of derivatives 0..continuity at the inner vertices. L c = 0 for a feasible
    perturbation c.
    """
    S, N = poly.segment_count, poly.degree + 1
    columns = []
    for index in range(S * N):
        basis = np.zeros(S * N)
        basis[index] = 1.0
        probe = PiecewisePolynomial(basis.reshape(S, N, 1), poly.segment_times_s)
        rows = []
        for order in range(N):
            left, right = probe.at_vertices(order)
            for v, vertex in enumerate(vertices):
                if order in vertex.constraints:
                    rows += [x for x in (left[v, 0], right[v, 0]) if not np.isnan(x)]
                elif 0 < v < S and order <= continuity:
                    rows.append(left[v, 0] - right[v, 0])
        columns.append(rows)
    return np.array(columns).T


def test_no_feasible_perturbation_lowers_the_cost() -> None:
    rng = np.random.default_rng(9)
    waypoints, times = random_problem(9, 5)
    vertices = vertices_from_waypoints(waypoints)
    poly = solve_min_derivative(vertices, times)
    L = constraint_operator(poly, vertices, continuity=SNAP)
    null = scipy.linalg.null_space(L / np.abs(L).max(axis=1, keepdims=True))
    assert null.shape[1] == 2 * poly.segment_count - 2  # 8S unknowns, 6S + 2 constraints
    cost = poly.derivative_cost(SNAP)
    S, N = poly.segment_count, poly.degree + 1
    for trial in range(50):
        step = (null @ rng.normal(size=(null.shape[1], 3))).reshape(S, N, 3)
        step *= 10.0 ** rng.uniform(-4, 0)
        perturbed = PiecewisePolynomial(poly.coefficients + step, times)
        assert np.abs(L @ step.reshape(S * N, 3)).max() < 1e-9, 'perturbation is infeasible'
        assert perturbed.derivative_cost(SNAP) > cost, f'trial {trial} beat the optimum'


@pytest.mark.parametrize(('m', 'times'), [(7, 'moderate'), (52, 0.1), (52, 30.0)])
def test_direct_solves_agree_with_clarabel(m: int, times: str | float) -> None:
    waypoints, segment_times = random_problem(10, m, times)
    vertices = vertices_from_waypoints(waypoints)
    fast = solve_min_derivative(vertices, segment_times)
    kkt = solve_min_derivative(vertices, segment_times, method='kkt')
    qp = solve_min_derivative(vertices, segment_times, solver='clarabel')
    t = np.linspace(0.0, fast.duration_s, 2000)
    scale = np.abs(waypoints).max()
    for name, other, atol in (('kkt', kkt, 1e-9), ('clarabel', qp, 1e-6)):
        difference = np.abs(fast.evaluate(t) - other.evaluate(t)).max()
        assert difference <= atol * scale, f'elimination vs {name}: {difference:.3g} m'
    assert qp.derivative_cost(SNAP) == pytest.approx(kkt.derivative_cost(SNAP), rel=1e-6)


# ---------------------------------------------------------------------------------------------
# Inequality constraints


def perpendicular_offsets(poly: PiecewisePolynomial, segment: int, a: np.ndarray,
                          b: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Per-axis offsets [T, 3] from the chord a-b at normalised times tau of ``segment``."""
    t = poly.breakpoints_s[segment] + tau * poly.segment_times_s[segment]
    direction = (b - a) / np.linalg.norm(b - a)
    relative = poly.evaluate(t) - a
    return relative - np.outer(relative @ direction, direction)


def test_corridor_is_respected_and_active() -> None:
    waypoints = np.array([[0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 5]], dtype=float)
    times = np.array([2.0, 2.0, 2.0])
    free = solve_min_derivative(vertices_from_waypoints(waypoints), times)
    samples = 15
    tau = np.arange(1, samples + 1) / (samples + 1)
    a, b = waypoints[1], waypoints[2]
    unconstrained = np.abs(perpendicular_offsets(free, 1, a, b, tau)).max()
    width = unconstrained / 3
    poly = solve_min_derivative(vertices_from_waypoints(waypoints), times,
                                corridors=[Corridor(1, width, samples)])
    offsets = np.abs(perpendicular_offsets(poly, 1, a, b, tau))
    assert offsets.max() <= width * (1 + 1e-6), f'corridor segment 1: {offsets.max()} > {width}'
    assert offsets.max() >= width * (1 - 1e-3), 'corridor not active: test would not fail'
    assert_hits(poly, vertices_from_waypoints(waypoints), atol=1e-7)
    assert_continuous(poly, range(SNAP + 1), rtol=1e-6, what='corridor: ')
    assert poly.derivative_cost(SNAP) > free.derivative_cost(SNAP)


@pytest.mark.parametrize('order', [Derivative.VELOCITY, Derivative.ACCELERATION])
def test_velocity_or_acceleration_bound_is_respected(order: Derivative) -> None:
    waypoints, times = random_problem(11, 5)
    free = solve_min_derivative(vertices_from_waypoints(waypoints), times)
    t_dense = np.linspace(0, free.duration_s, 3000)
    bound = 0.9 * np.abs(free.evaluate(t_dense, order)).max()  # active: 10 % below the peak
    name = 'velocity_mps' if order == Derivative.VELOCITY else 'acceleration_mps2'
    bounds = DerivativeBounds(**{name: bound}, samples_per_segment=25)
    poly = solve_min_derivative(vertices_from_waypoints(waypoints), times, bounds=bounds)
    t_samples = (poly.breakpoints_s[:-1, None]
                 + poly.segment_times_s[:, None] * np.linspace(0, 1, 25)).reshape(-1)
    at_samples = np.abs(poly.evaluate(t_samples, order)).max()
    assert at_samples <= bound * (1 + 1e-6), f'derivative {order}: {at_samples} > {bound}'
    assert at_samples >= bound * (1 - 1e-3), 'bound not active: the test would not fail'
    between = np.abs(poly.evaluate(t_dense, order)).max()
    assert between <= bound * 1.05, f'derivative {order} between samples: {between}'
    assert_hits(poly, vertices_from_waypoints(waypoints), atol=1e-7)


def test_unreachable_bounds_are_infeasible() -> None:
    waypoints = np.array([[0, 0, 0], [10, 0, 0], [20, 0, 0]], dtype=float)
    with pytest.raises(InfeasibleError, match='bounds'):
        solve_min_derivative(vertices_from_waypoints(waypoints), [1.0, 1.0],
                             bounds=DerivativeBounds(velocity_mps=1.0))


def test_solver_failure_names_a_reproducible_problem(monkeypatch: pytest.MonkeyPatch) -> None:
    # A real clarabel run stopped after one iteration: a genuine solver failure.
    monkeypatch.setitem(qp.SOLVER_OPTIONS, 'clarabel', {'max_iter': 1})
    waypoints, times = random_problem(12, 4)
    corridors = [Corridor(1, 0.5)]
    with pytest.raises(SolverError, match='clarabel') as caught:
        solve_min_derivative(vertices_from_waypoints(waypoints), times, corridors=corridors)
    path = Path(str(caught.value).split("load_problem('")[1].split("'")[0])
    monkeypatch.setitem(qp.SOLVER_OPTIONS, 'clarabel', {})
    try:
        kwargs = load_problem(path)
    finally:
        path.unlink()
    np.testing.assert_array_equal(kwargs['segment_times_s'], times)
    assert kwargs['corridors'] == tuple(corridors)
    poly = solve_min_derivative(**kwargs)  # type: ignore[arg-type]
    assert_hits(poly, vertices_from_waypoints(waypoints), atol=1e-7)


# ---------------------------------------------------------------------------------------------
# Bad input


@pytest.mark.parametrize(('waypoints', 'times', 'match'), [
    ([[0, 0, 0]], [], r'\[M >= 2, 3\]'),
    ([[0, 0, 0], [1, 1]], [1.0], 'numeric|shape'),
    ([[0, 0, 0], [1, np.nan, 1]], [1.0], r'waypoints_world\[1\]'),
    ([[0, 0, 0], [1, 1, 1]], [0.0], r'segment_times_s\[0\]=0.0'),
    ([[0, 0, 0], [1, 1, 1], [2, 2, 2]], [1.0, -2.0], r'segment_times_s\[1\]=-2.0'),
    ([[0, 0, 0], [1, 1, 1]], [1.0, 1.0], 'segment_times_s has 2 entries, expected 1'),
    ([[0, 0, 0], [1, 1, 1]], [np.inf], r'segment_times_s\[0\]=inf'),
])
def test_bad_waypoints_and_times(waypoints: list, times: list[float], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        plan_flat_trajectory(waypoints, times)


def test_bad_vertices_and_options() -> None:
    vertices = vertices_from_waypoints(np.eye(3))
    with pytest.raises(ConfigError, match='at least 2 vertices'):
        solve_min_derivative(vertices[:1], [])
    with pytest.raises(ConfigError, match='dimension'):
        solve_min_derivative([vertices[0], Vertex.fixed([0.0, 1.0])], [1.0])
    with pytest.raises(ConfigError, match='daqp'):
        solve_min_derivative(vertices, [1.0, 1.0], solver='daqp')
    with pytest.raises(ConfigError, match='not available'):
        solve_min_derivative(vertices, [1.0, 1.0], solver='no-such-solver')
    with pytest.raises(ConfigError, match=r'corridor\.segment=5'):
        solve_min_derivative(vertices, [1.0, 1.0], corridors=[Corridor(5, 1.0)])
    with pytest.raises(ConfigError, match=r'corridor\.half_width_m=0'):
        Corridor(0, 0.0)
    with pytest.raises(ConfigError, match='velocity_mps=-1'):
        DerivativeBounds(velocity_mps=-1.0)
    with pytest.raises(ConfigError, match='cannot set'):
        solve_min_derivative([Vertex({9: [0.0]}), Vertex.fixed([1.0])], [1.0])
    with pytest.raises(ConfigError, match='velocity_mps'):
        BoundaryCondition(velocity_mps=(1.0, np.nan, 0.0))
    with pytest.raises(ConfigError, match='vertex position'):
        Vertex.fixed([0.0, np.inf, 0.0])


def test_contradicting_constraints_are_infeasible() -> None:
    # One degree-7 segment has 8 coefficients; fixing derivatives 0..4 at both ends asks 10.
    rng = np.random.default_rng(13)
    start = Vertex({r: rng.normal(size=3) for r in range(5)})
    end = Vertex({r: rng.normal(size=3) for r in range(5)})
    with pytest.raises(InfeasibleError, match='contradict'):
        solve_min_derivative([start, end], [1.0])


@pytest.mark.parametrize('method', ['auto', 'kkt'])
def test_under_determined_problem_is_named(method: str) -> None:
    # Two waypoints with free ends: every cubic through them has zero snap.
    with pytest.raises(ConfigError, match='under-determined'):
        solve_min_derivative([Vertex.fixed([0.0, 0.0]), Vertex.fixed([1.0, 2.0])], [1.0],
                             method=method)  # type: ignore[arg-type]
