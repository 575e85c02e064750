"""Minimum-derivative piecewise polynomials through vertices: the QP of Mellinger and Kumar.

Problem (per dimension, coefficients ``c`` of all segments stacked, see
:mod:`uav_synth.mst.polynomial` for the storage convention)::

    min  c' Q c          Q = blockdiag(T_i^(1 - 2k) Q_unit)   (integral of |d^k p/dt^k|^2)
    s.t. A c = b         fixed vertex derivatives, continuity at inner vertices
         G c <= h        optional: corridors, sampled per-axis velocity/acceleration bounds

Every segment lives on unit time tau in [0, 1] (Richter et al. 2016), so ``Q_unit`` and the
constraint rows are unit-time templates scaled per segment, and the problem stays well
conditioned for segment times from 0.1 s to 30 s.

Three ways to solve it, picked by :func:`solve_min_derivative`:

* **elimination** (the fast path, equality-only, :mod:`uav_synth.mst.elimination`): the
  unknowns are the vertex derivatives ``0..k-1`` (Richter's parametrisation for degree 2k-1;
  shared between the two segments of an inner vertex, so continuity up to k-1 holds by
  construction). The fixed ones are eliminated and one small Jacobi-scaled solve handles all D
  dimensions at once (multi-RHS). The index bookkeeping is cached per problem shape. The
  optimum of this problem is C^(2k-2) at inner vertices whose derivative k-1 is free (the
  natural conditions of the Euler-Lagrange equation), so it equals the optimum with continuity
  enforced up to k; the fast path is used only when that holds.
* **kkt** (reference, equality-only): the full, unreduced KKT system of the QP above in the
  tau-coefficients, solved with ``scipy.linalg.solve``; handles any degree, continuity order
  and fixed derivative.
* **qp**: qpsolvers with an explicitly named solver (``'clarabel'`` default; ``'piqp'`` is also
  exact when installed; ``'daqp'`` was measured wrong on 50-waypoint problems and is refused).
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Sequence
from typing import Any, Literal, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uav_common.configuration import require
from uav_common.errors import ConfigError
from uav_synth.errors import InfeasibleError, SolverError
from uav_synth.mst.derivatives import Derivative, derivative_name
from uav_synth.mst.elimination import _elimination_applicable, _solve_elimination
from uav_synth.mst.polynomial import PiecewisePolynomial, derivative_factors, unit_cost_matrix
from uav_synth.mst.problem import (
    UNDER_DETERMINED,
    Corridor,
    DerivativeBounds,
    _check_segment_times,
    _Pattern,
    _pattern_from_vertices,
    _save_problem,
)
from uav_synth.mst.vertex import Vertex, check_vertices

logger = logging.getLogger(__name__)

DEFAULT_SOLVER = 'clarabel'
# Tighter than clarabel's 1e-8 defaults: the optimum is compared against a direct solve.
SOLVER_OPTIONS: dict[str, dict[str, Any]] = {  # keyword options passed to the solver
    'clarabel': {'tol_gap_abs': 1e-10, 'tol_gap_rel': 1e-10, 'tol_feas': 1e-10},
}
REFUSED_SOLVERS = {'daqp': 'it returned wrong optima on 50-waypoint problems'}
Method = Literal['auto', 'elimination', 'kkt', 'qp']


# ---------------------------------------------------------------------------------------------
# Reference formulation in the tau-coefficients (KKT and QP)


def _cost_matrix(times: NDArray[np.float64], degree: int, k: int) -> NDArray[np.float64]:
    """Block-diagonal Q [S*(n+1), S*(n+1)], normalised by the median segment weight."""
    weights = times ** (1.0 - 2.0 * k)
    weights = weights / np.median(weights)  # a global scale does not move the optimum
    # float64 in, float64 out (the numpy stubs widen kron to floating)
    return cast(NDArray[np.float64], np.kron(np.diag(weights), unit_cost_matrix(degree, k)))


def _derivative_row(degree: int, order: int, tau: float) -> NDArray[np.float64]:
    """Row r with ``r @ c = d^order p / dtau^order`` at ``tau``: [n+1]."""
    f = derivative_factors(degree, order)
    j = np.arange(degree + 1)
    with np.errstate(invalid='ignore'):
        powers = np.where(j >= order, float(tau) ** np.maximum(j - order, 0), 0.0)
    return f * powers


def _equality_constraints(pattern: _Pattern, times: NDArray[np.float64], degree: int,
                          continuity: int) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                    list[str]]:
    """A [E, S*(n+1)], b [E, D] and a label per row (for error messages)."""
    segments = times.size
    N = degree + 1
    rows: list[NDArray[np.float64]] = []
    rhs: list[NDArray[np.float64]] = []
    labels: list[str] = []
    zero = np.zeros(pattern.dimension)

    def value_row(segment: int, tau: float, order: int, value: NDArray[np.float64],
                  label: str) -> None:
        # Scaled by T^order: the row is the tau-derivative, the right-hand side T^r * value.
        row = np.zeros(segments * N)
        row[segment * N:(segment + 1) * N] = _derivative_row(degree, order, tau)
        rows.append(row)
        rhs.append(value * times[segment] ** order)
        labels.append(label)

    for v in range(segments + 1):
        inner = 0 < v < segments
        for r in range(N):
            is_fixed = bool(pattern.fixed[v, r])
            name = f'vertex {v} {derivative_name(r)}'
            if inner and r <= continuity:
                t_ref = math.sqrt(times[v - 1] * times[v])
                row = np.zeros(segments * N)
                row[(v - 1) * N:v * N] = (_derivative_row(degree, r, 1.0)
                                          * (t_ref / times[v - 1]) ** r)
                row[v * N:(v + 1) * N] = -(_derivative_row(degree, r, 0.0)
                                           * (t_ref / times[v]) ** r)
                rows.append(row)
                rhs.append(zero)
                labels.append(f'{name} continuity')
                if is_fixed:
                    value_row(v, 0.0, r, pattern.values[v, r], f'{name} fixed')
            elif is_fixed:
                if v < segments:
                    value_row(v, 0.0, r, pattern.values[v, r], f'{name} fixed')
                if v > 0:
                    value_row(v - 1, 1.0, r, pattern.values[v, r], f'{name} fixed')
    return np.array(rows), np.array(rhs).reshape(len(rows), pattern.dimension), labels


def _diagnose_equalities(A: NDArray[np.float64], b: NDArray[np.float64],
                         labels: list[str]) -> None:
    """Raise the error that explains why the equality constraints have no unique optimum."""
    row_norm = np.abs(A).max(axis=1, keepdims=True)
    solution, *_ = np.linalg.lstsq(A / row_norm, b / row_norm, rcond=None)
    residual = (np.abs(A @ solution - b) / row_norm).max(axis=1)
    scale = (np.abs(A) @ np.abs(solution) + np.abs(b)).max(axis=1) / row_norm[:, 0]
    scale = scale + np.abs(b / row_norm).max()
    worst = int(np.argmax(residual / (scale + 1e-300)))
    if residual[worst] > 1e-8 * (scale[worst] + 1e-300):
        msg = (f'the vertex constraints contradict each other (cannot satisfy '
               f'{labels[worst]}); {A.shape[0]} equality constraints on {A.shape[1]} '
               'coefficients per dimension')
        raise InfeasibleError(msg)
    raise ConfigError(UNDER_DETERMINED)


def _ruiz_scaling(K: NDArray[np.float64], iterations: int = 10) -> NDArray[np.float64]:
    """Diagonal d such that ``diag(d) K diag(d)`` has rows of max-norm close to 1."""
    scale = np.ones(K.shape[0])
    for _ in range(iterations):
        row = np.abs(K * scale[:, None] * scale[None, :]).max(axis=1)
        row[row == 0.0] = 1.0
        scale /= np.sqrt(row)
    return scale


def _solve_kkt(pattern: _Pattern, times: NDArray[np.float64], degree: int, k: int,
               continuity: int) -> NDArray[np.float64]:
    """Coefficients [S, n+1, D] from the full KKT system [[2Q, A'], [A, 0]]."""
    segments, N = times.size, degree + 1
    A, b, labels = _equality_constraints(pattern, times, degree, continuity)
    if A.shape[0] > A.shape[1]:
        _diagnose_equalities(A, b, labels)
    Q = _cost_matrix(times, degree, k)
    n, e = A.shape[1], A.shape[0]
    K = np.zeros((n + e, n + e))
    K[:n, :n] = 2.0 * Q
    K[:n, n:] = A.T
    K[n:, :n] = A
    rhs = np.zeros((n + e, pattern.dimension))
    rhs[n:] = b
    # Ruiz equilibration: segment weights T^(1-2k) span many decades when short and long
    # segments mix; a symmetric diagonal scaling removes that without moving the solution.
    scale = _ruiz_scaling(K)
    import scipy.linalg  # the batched elimination path (what the generator runs) needs none

    try:
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', scipy.linalg.LinAlgWarning)
            scaled = scipy.linalg.solve(K * scale[:, None] * scale[None, :],
                                        rhs * scale[:, None])
    except np.linalg.LinAlgError:
        _diagnose_equalities(A, b, labels)
        raise  # _diagnose_equalities always raises; this satisfies the type checker
    solution = scaled * scale[:, None]
    # Backward error of the constraints: relative to the size of the terms in each row.
    x = solution[:n]
    residual = np.abs(A @ x - b)
    size = np.abs(A) @ np.abs(x) + np.abs(b)
    floor = np.abs(b).max(axis=0) + 1e-300  # [D] for rows whose terms are all ~0 (rest)
    if not np.all(np.isfinite(x)) or np.any(residual > 1e-7 * (size + floor)):
        _diagnose_equalities(A, b, labels)
    return solution[:n].reshape(segments, N, pattern.dimension)


def _inequality_constraints(pattern: _Pattern, times: NDArray[np.float64], degree: int,
                            corridors: Sequence[Corridor], bounds: DerivativeBounds | None
                            ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """G [I, D*S*(n+1)], h [I] over all dimensions stacked (dimension-major)."""
    segments, N, D = times.size, degree + 1, pattern.dimension
    width = segments * N
    G_rows: list[NDArray[np.float64]] = []
    h_rows: list[NDArray[np.float64]] = []
    for corridor in corridors:
        i = corridor.segment
        if i >= segments:
            msg = (f'corridor.segment={i!r} is invalid: must be < {segments}, the number of '
                   'segments')
            raise ConfigError(msg)
        if not (pattern.fixed[i, 0] and pattern.fixed[i + 1, 0]):
            msg = f'corridor on segment {i} needs fixed positions at vertices {i} and {i + 1}'
            raise ConfigError(msg)
        a, b = pattern.values[i, 0], pattern.values[i + 1, 0]
        length = float(np.linalg.norm(b - a))
        if length == 0.0:
            msg = f'corridor on segment {i}: vertices {i} and {i + 1} coincide'
            raise ConfigError(msg)
        direction = (b - a) / length
        perpendicular = np.eye(D) - np.outer(direction, direction)  # [D, D]
        for tau in np.arange(1, corridor.samples + 1) / (corridor.samples + 1):
            phi = _derivative_row(degree, 0, tau)
            # [component j, dimension d, coefficient], then [D, D * width]
            block: NDArray[np.float64] = np.zeros((D, D, width))
            block[:, :, i * N:(i + 1) * N] = perpendicular[:, :, None] * phi
            block = block.reshape(D, D * width)
            offset = perpendicular @ a  # [D]
            G_rows += [block, -block]
            h_rows += [corridor.half_width_m + offset, corridor.half_width_m - offset]
    if bounds is not None:
        taus = np.linspace(0.0, 1.0, bounds.samples_per_segment)
        for order, bound in bounds.by_order().items():
            phis = np.array([_derivative_row(degree, order, tau) for tau in taus])  # [n_s, N]
            for i in range(segments):
                for d in range(D):
                    block = np.zeros((taus.size, D * width))
                    start = d * width + i * N
                    block[:, start:start + N] = phis
                    limit = np.full(taus.size, bound * times[i] ** order)
                    G_rows += [block, -block]
                    h_rows += [limit, limit]
    if not G_rows:
        return np.zeros((0, D * width)), np.zeros(0)
    return np.vstack(G_rows), np.concatenate(h_rows)


def _check_solver(solver: str, available: Sequence[str]) -> None:
    """Refuse a solver known to give wrong answers here, or one that is not installed."""
    if solver in REFUSED_SOLVERS:
        msg = f'solver={solver!r} is refused: {REFUSED_SOLVERS[solver]}; use clarabel or piqp'
        raise ConfigError(msg)
    if solver not in available:
        msg = (f'solver={solver!r} is not available (installed: '
               f'{", ".join(sorted(available))})')
        raise ConfigError(msg)


def _infeasible_error(corridors: Sequence[Corridor], bounds: DerivativeBounds | None,
                      solver: str, status: str) -> InfeasibleError:
    """The error of a solver that found the inequality constraints infeasible."""
    what = []
    if corridors:
        what.append('corridor(s) on segment(s) ' + ', '.join(str(c.segment) for c in corridors))
    if bounds is not None:
        what.append(f'bounds {bounds.by_order()}')
    msg = (f'no trajectory meets the inequality constraints ({"; ".join(what)}) '
           f'together with the vertex constraints (solver {solver!r}: {status})')
    return InfeasibleError(msg)


def _solve_qp(pattern: _Pattern, times: NDArray[np.float64], degree: int, k: int,
              continuity: int, corridors: Sequence[Corridor], bounds: DerivativeBounds | None,
              solver: str) -> NDArray[np.float64]:
    """Coefficients [S, n+1, D] from qpsolvers with the named solver (all D at once)."""
    import qpsolvers  # only this path needs it; keeps the import of the fast path light
    import scipy.sparse as sparse

    _check_solver(solver, qpsolvers.available_solvers)
    segments, N, D = times.size, degree + 1, pattern.dimension
    A, b, labels = _equality_constraints(pattern, times, degree, continuity)
    if A.shape[0] > A.shape[1]:
        _diagnose_equalities(A, b, labels)
    G, h = _inequality_constraints(pattern, times, degree, corridors, bounds)
    eye = sparse.identity(D, format='csc')
    P = sparse.kron(eye, sparse.csc_matrix(2.0 * _cost_matrix(times, degree, k)), format='csc')
    A_all = sparse.kron(eye, sparse.csc_matrix(A), format='csc')
    b_all = b.T.reshape(-1)
    problem = qpsolvers.Problem(
        P, np.zeros(P.shape[0]),
        sparse.csc_matrix(G) if G.shape[0] else None, h if G.shape[0] else None,
        A_all, b_all)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')  # the status is inspected below
        try:
            solution = qpsolvers.solve_problem(problem, solver=solver,
                                               **SOLVER_OPTIONS.get(solver, {}))
        except Exception as exc:
            path = _save_problem(pattern, times, degree, k, continuity, corridors, bounds)
            msg = (f'solver {solver!r} raised {type(exc).__name__}: {exc}; reproduce with '
                   f'uav_synth.mst.problem.load_problem({str(path)!r}) and '
                   f'solve_min_derivative(..., solver={solver!r})')
            raise SolverError(msg) from exc
    status = str(solution.extras.get('status', 'unknown'))
    # Clarabel's reduced-accuracy optimum: kept if it passes the residual check below.
    almost = status.lower().startswith('almostsolved') and solution.x is not None
    if almost:
        logger.warning('solver %r stopped at reduced accuracy (%s)', solver, status)
    if (not solution.found or solution.x is None) and not almost:
        if 'infeasible' in status.lower():
            raise _infeasible_error(corridors, bounds, solver, status)
        path = _save_problem(pattern, times, degree, k, continuity, corridors, bounds)
        msg = (f'solver {solver!r} failed with status {status}; reproduce with '
               f'uav_synth.mst.problem.load_problem({str(path)!r}) and '
               f'solve_min_derivative(..., solver={solver!r})')
        raise SolverError(msg)
    x = np.asarray(solution.x, dtype=np.float64)
    residual = np.abs(A_all @ x - b_all).max(initial=0.0)
    if not np.isfinite(residual) or residual > 1e-5 * (1.0 + np.abs(b_all).max()):
        path = _save_problem(pattern, times, degree, k, continuity, corridors, bounds)
        msg = (f'solver {solver!r} returned a point that violates the equality constraints by '
               f'{residual:.3g}; reproduce with uav_synth.mst.problem.load_problem('
               f'{str(path)!r}) and solve_min_derivative(..., solver={solver!r})')
        raise SolverError(msg)
    return x.reshape(D, segments, N).transpose(1, 2, 0)


# ---------------------------------------------------------------------------------------------
# Public entry points


def _solve_pattern(pattern: _Pattern, times: NDArray[np.float64], *, cost_derivative: int,
                   degree: int, continuity: int | None, corridors: Sequence[Corridor],
                   bounds: DerivativeBounds | None, solver: str | None,
                   method: Method) -> NDArray[np.float64]:
    k = int(cost_derivative)
    if not 1 <= k <= degree:
        msg = f'cost_derivative={cost_derivative!r} is invalid: must be in 1..degree={degree}'
        raise ConfigError(msg)
    continuity = k if continuity is None else int(continuity)
    if not 0 <= continuity <= degree:
        msg = f'continuity={continuity!r} is invalid: must be in 0..degree={degree}'
        raise ConfigError(msg)
    inequalities = bool(corridors) or (bounds is not None and bool(bounds.by_order()))
    if method == 'auto':
        if inequalities or solver is not None:
            method = 'qp'
        elif _elimination_applicable(pattern.fixed, degree, k, continuity):
            return _solve_elimination(pattern, times, k)
        else:
            method = 'kkt'
    if method == 'qp':
        return _solve_qp(pattern, times, degree, k, continuity, corridors, bounds,
                         solver or DEFAULT_SOLVER)
    if inequalities:
        msg = f'method={method!r} cannot handle corridors or bounds: use method="qp"'
        raise ConfigError(msg)
    if method == 'elimination':
        if not _elimination_applicable(pattern.fixed, degree, k, continuity):
            msg = (f'method="elimination" needs degree = 2k-1 = {2 * k - 1}, continuity in '
                   f'{k - 1}..{2 * k - 2}, no fixed derivative >= {k} and no fixed '
                   f'{derivative_name(2 * k - 1 - continuity)}.. at inner vertices')
            raise ConfigError(msg)
        return _solve_elimination(pattern, times, k)
    if method == 'kkt':
        return _solve_kkt(pattern, times, degree, k, continuity)
    msg = f"method={method!r} is invalid: must be 'auto', 'elimination', 'kkt' or 'qp'"
    raise ConfigError(msg)


def solve_min_derivative(vertices: Sequence[Vertex], segment_times_s: ArrayLike, *,
                         cost_derivative: int = Derivative.SNAP, degree: int = 7,
                         continuity: int | None = None, corridors: Sequence[Corridor] = (),
                         bounds: DerivativeBounds | None = None, solver: str | None = None,
                         method: Method = 'auto') -> PiecewisePolynomial:
    """The piecewise polynomial through ``vertices`` minimising the squared derivative cost.

    Args:
        vertices: M >= 2 vertices of the same dimension D.
        segment_times_s: [M-1] segment durations, > 0.
        cost_derivative: k; minimises ``integral |d^k p / dt^k|^2 dt`` (SNAP for positions,
            ACCELERATION for yaw).
        degree: n of every segment polynomial (2k-1 is the natural choice).
        continuity: Highest derivative made continuous at inner vertices; default k (as
            Mellinger and Kumar: continuity of the first k derivatives).
        corridors: Optional corridor constraints (solved with qpsolvers).
        bounds: Optional sampled per-axis velocity/acceleration bounds (qpsolvers).
        solver: qpsolvers solver name; given, the QP path is used even without
            inequalities. Default for inequality problems: 'clarabel'.
        method: 'auto' (elimination when valid, else KKT; qp with inequalities or a solver),
            or force 'elimination', 'kkt' or 'qp'.

    Returns:
        The optimal PiecewisePolynomial, coefficients [M-1, n+1, D].

    Raises:
        ConfigError: Invalid vertices, times, options, or an under-determined problem.
        InfeasibleError: Contradicting vertex constraints, or corridors/bounds that cannot be
            met.
        SolverError: The QP solver failed (the message says how to reproduce it).
    """
    vertices = check_vertices(vertices)
    require(isinstance(degree, int) and degree >= 1, 'degree', degree, 'an int >= 1')
    times = _check_segment_times(segment_times_s, len(vertices) - 1)
    pattern = _pattern_from_vertices(vertices, degree)
    coefficients = _solve_pattern(pattern, times, cost_derivative=cost_derivative,
                                  degree=degree, continuity=continuity, corridors=corridors,
                                  bounds=bounds, solver=solver, method=method)
    return PiecewisePolynomial._trusted(coefficients, times)

