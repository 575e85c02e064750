"""Minimum-derivative piecewise polynomials through vertices: the QP of Mellinger and Kumar.

Problem (per dimension, coefficients ``c`` of all segments stacked, see
:mod:`uav_synth.polynomial` for the storage convention)::

    min  c' Q c          Q = blockdiag(T_i^(1 - 2k) Q_unit)   (integral of |d^k p/dt^k|^2)
    s.t. A c = b         fixed vertex derivatives, continuity at inner vertices
         G c <= h        optional: corridors, sampled per-axis velocity/acceleration bounds

Every segment lives on unit time tau in [0, 1] (Richter et al. 2016), so ``Q_unit`` and the
constraint rows are unit-time templates scaled per segment, and the problem stays well
conditioned for segment times from 0.1 s to 30 s.

Three ways to solve it, picked by :func:`solve_min_derivative`:

* **elimination** (the fast path, equality-only): the unknowns are the vertex derivatives
  ``0..k-1`` (Richter's parametrisation for degree 2k-1; shared between the two segments of an
  inner vertex, so continuity up to k-1 holds by construction). The fixed ones are eliminated
  and one small Jacobi-scaled Cholesky solve handles all D dimensions at once (multi-RHS). The
  index bookkeeping is cached per problem shape. The optimum of this problem is C^(2k-2) at
  inner vertices whose derivative k-1 is free (the natural conditions of the Euler-Lagrange
  equation), so it equals the optimum with continuity enforced up to k; the fast path is used
  only when that holds.
* **kkt** (reference, equality-only): the full, unreduced KKT system of the QP above in the
  tau-coefficients, solved with ``scipy.linalg.solve``; handles any degree, continuity order
  and fixed derivative.
* **qp**: qpsolvers with an explicitly named solver (``'clarabel'`` default; ``'piqp'`` is also
  exact when installed; ``'daqp'`` was measured wrong on 50-waypoint problems and is refused).
"""

from __future__ import annotations

import logging
import math
import os
import tempfile
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np
import scipy.linalg
import scipy.sparse as sparse
from numpy.typing import ArrayLike, NDArray

from uav_common.configuration import require
from uav_common.errors import ConfigError
from uav_synth.derivatives import Derivative, derivative_name
from uav_synth.errors import InfeasibleError, SolverError
from uav_synth.polynomial import PiecewisePolynomial, derivative_factors, unit_cost_matrix
from uav_synth.vertex import Vertex, check_vertices

logger = logging.getLogger(__name__)

DEFAULT_SOLVER = 'clarabel'
# Tighter than clarabel's 1e-8 defaults: the optimum is compared against a direct solve.
SOLVER_OPTIONS: dict[str, dict[str, Any]] = {  # keyword options passed to the solver
    'clarabel': {'tol_gap_abs': 1e-10, 'tol_gap_rel': 1e-10, 'tol_feas': 1e-10},
}
REFUSED_SOLVERS = {'daqp': 'it returned wrong optima on 50-waypoint problems'}
Method = Literal['auto', 'elimination', 'kkt', 'qp']


# ---------------------------------------------------------------------------------------------
# Inequality constraints


@dataclass(frozen=True)
class Corridor:
    """Keep segment ``segment`` (from vertex ``segment`` to ``segment + 1``) near its chord.

    Mellinger and Kumar 2011: every component of the offset from the straight line between
    the two vertex positions is at most ``half_width_m`` (an infinity-norm tube), enforced at
    ``samples`` evenly spaced interior points of the segment.
    """

    segment: int
    half_width_m: float
    samples: int = 10

    def __post_init__(self) -> None:
        require(isinstance(self.segment, int) and self.segment >= 0, 'corridor.segment',
                self.segment, 'an int >= 0')
        require(math.isfinite(self.half_width_m) and self.half_width_m > 0,
                'corridor.half_width_m', self.half_width_m, 'finite and > 0')
        require(isinstance(self.samples, int) and self.samples >= 1, 'corridor.samples',
                self.samples, 'an int >= 1')


@dataclass(frozen=True)
class DerivativeBounds:
    """Per-axis bounds ``|d^r p_d / dt^r| <= bound``, sampled at points of every segment.

    Attributes:
        velocity_mps: Bound on every velocity component, or None.
        acceleration_mps2: Bound on every acceleration component, or None.
        samples_per_segment: Sample points per segment, evenly spaced including both ends.
    """

    velocity_mps: float | None = None
    acceleration_mps2: float | None = None
    samples_per_segment: int = 12

    def __post_init__(self) -> None:
        for name in ('velocity_mps', 'acceleration_mps2'):
            value = getattr(self, name)
            require(value is None or (math.isfinite(value) and value > 0), f'bounds.{name}',
                    value, 'None or finite and > 0')
        require(isinstance(self.samples_per_segment, int) and self.samples_per_segment >= 2,
                'bounds.samples_per_segment', self.samples_per_segment, 'an int >= 2')

    def by_order(self) -> dict[int, float]:
        """``{derivative order: bound}`` for the bounds that are set."""
        found = {Derivative.VELOCITY: self.velocity_mps,
                 Derivative.ACCELERATION: self.acceleration_mps2}
        return {int(k): float(v) for k, v in found.items() if v is not None}


# ---------------------------------------------------------------------------------------------
# Problem description shared by the three methods


@dataclass(frozen=True, eq=False)
class _Pattern:
    """The vertices as arrays: which derivative is fixed where, and to what.

    Attributes:
        fixed: [M, R] bool, ``fixed[v, r]``: derivative r fixed at vertex v.
        values: [M, R, D] the fixed values (0 where free), SI units.
    """

    fixed: NDArray[np.bool_]
    values: NDArray[np.float64]

    @property
    def vertex_count(self) -> int:
        return int(self.fixed.shape[0])

    @property
    def dimension(self) -> int:
        return int(self.values.shape[2])


def _pattern_from_vertices(vertices: Sequence[Vertex], degree: int) -> _Pattern:
    orders = degree + 1
    for index, vertex in enumerate(vertices):
        for order in vertex.constraints:
            if order > degree:
                msg = (f'vertex {index} fixes {derivative_name(order)}, which a degree-{degree}'
                       ' polynomial cannot set independently (raise degree)')
                raise ConfigError(msg)
    fixed = np.zeros((len(vertices), orders), dtype=bool)
    values = np.zeros((len(vertices), orders, vertices[0].dimension))
    for index, vertex in enumerate(vertices):
        for order, value in vertex.constraints.items():
            fixed[index, order] = True
            values[index, order] = value
    return _Pattern(fixed, values)


def _check_segment_times(segment_times_s: ArrayLike, segments: int) -> NDArray[np.float64]:
    try:
        times = np.asarray(segment_times_s, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        msg = f'segment_times_s must be numeric: {exc}'
        raise ConfigError(msg) from exc
    if times.size != segments:
        msg = (f'segment_times_s has {times.size} entries, expected {segments} '
               f'(one per segment between {segments + 1} vertices)')
        raise ConfigError(msg)
    bad = ~(np.isfinite(times) & (times > 0))
    if bad.any():
        index = int(np.flatnonzero(bad)[0])
        msg = (f'segment_times_s[{index}]={float(times[index])!r} is invalid: every segment '
               'time must be finite and > 0')
        raise ConfigError(msg)
    return times


# ---------------------------------------------------------------------------------------------
# Fast path: elimination of the fixed vertex derivatives (Richter et al. 2016)


@lru_cache(maxsize=16)
def _richter_unit_matrices(k: int, cost_order: int) -> tuple[NDArray[np.float64],
                                                             NDArray[np.float64]]:
    """(M [2k, 2k], H [2k, 2k]) on unit time for degree 2k-1.

    ``c = M @ [d_0; d_1]`` maps the tau-derivatives 0..k-1 at tau = 0 and tau = 1 to the
    coefficients; ``H = M' Q_unit M`` is the cost in those derivatives.
    """
    degree = 2 * k - 1
    A = np.zeros((2 * k, 2 * k))
    for r in range(k):
        A[r] = 0.0
        A[r, r] = math.factorial(r)
        A[k + r] = derivative_factors(degree, r)
    # float64 in, float64 out (the numpy stubs widen linalg results to floating)
    M = cast(NDArray[np.float64], np.linalg.inv(A))
    H = M.T @ unit_cost_matrix(degree, cost_order) @ M
    H = 0.5 * (H + H.T)
    M.setflags(write=False)
    H.setflags(write=False)
    return M, H


@dataclass(frozen=True, eq=False)
class _EliminationTemplate:
    """Index bookkeeping of one problem shape (segments, k, fixed pattern), built once."""

    k: int
    segments: int
    free_count: int
    target: NDArray[np.intp]  # [S * 4k^2] flat index into the permuted [nv, nv] matrix
    inverse: NDArray[np.intp]  # [nv] position of every vertex derivative in the permuted order
    segment_vars: NDArray[np.intp]  # [S, 2k] vertex-derivative index of each segment end
    fixed_vertex: NDArray[np.intp]  # [nF] vertex of each fixed unknown, permuted order
    fixed_order: NDArray[np.intp]  # [nF] its derivative order
    cost_exponent: NDArray[np.float64]  # [2k] s = T^e: H_i = H_unit * s s'
    time_exponent: NDArray[np.float64]  # [2k] tau-derivative = T^r * real-time derivative


@lru_cache(maxsize=256)
def _elimination_template(segments: int, k: int, fixed_bytes: bytes) -> _EliminationTemplate:
    fixed = np.frombuffer(fixed_bytes, dtype=bool).reshape(segments + 1, k)
    nv = (segments + 1) * k
    flat_fixed = fixed.reshape(-1)
    order = np.concatenate((np.flatnonzero(~flat_fixed), np.flatnonzero(flat_fixed)))
    inverse = np.empty(nv, dtype=np.intp)
    inverse[order] = np.arange(nv)
    base = np.arange(segments)[:, None] * k
    segment_vars = np.concatenate((base + np.arange(k), base + k + np.arange(k)), axis=1)
    permuted = inverse[segment_vars]  # [S, 2k]
    target = (permuted[:, :, None] * nv + permuted[:, None, :]).reshape(-1)
    fixed_vars = order[int((~flat_fixed).sum()):]
    r = np.tile(np.arange(k), 2).astype(np.float64)
    return _EliminationTemplate(
        k=k, segments=segments, free_count=int((~flat_fixed).sum()), target=target,
        inverse=inverse, segment_vars=segment_vars, fixed_vertex=fixed_vars // k,
        fixed_order=fixed_vars % k, cost_exponent=r + 0.5 - k, time_exponent=r)


def _elimination_applicable(fixed: NDArray[np.bool_], degree: int, k: int,
                            continuity: int) -> bool:
    """Whether the fast path gives the optimum of the problem as posed (module docstring)."""
    if degree != 2 * k - 1 or not k - 1 <= continuity <= 2 * k - 2:
        return False
    if fixed[:, k:].any():
        return False
    # An inner vertex that fixes derivative r breaks continuity of 2k-1-r at the optimum.
    return not fixed[1:-1, 2 * k - 1 - continuity:k].any()


def _solve_elimination(pattern: _Pattern, times: NDArray[np.float64], k: int
                       ) -> NDArray[np.float64]:
    """Coefficients [S, 2k, D] by elimination; see the module docstring."""
    segments = times.size
    fixed = np.ascontiguousarray(pattern.fixed[:, :k])
    template = _elimination_template(segments, k, fixed.tobytes())
    M, H_unit = _richter_unit_matrices(k, k)
    nv = (segments + 1) * k
    nf = template.free_count
    s = times[:, None] ** template.cost_exponent  # [S, 2k]
    H_all = H_unit * (s[:, :, None] * s[:, None, :])  # [S, 2k, 2k]
    # With weights, bincount returns float64 (the numpy stubs say intp).
    H = cast(NDArray[np.float64],
             np.bincount(template.target, H_all.reshape(-1), minlength=nv * nv)).reshape(nv, nv)
    d_fixed = pattern.values[template.fixed_vertex, template.fixed_order]  # [nF, D] SI
    if nf:
        H_pp = H[:nf, :nf]
        rhs = -(H[:nf, nf:] @ d_fixed)  # [nF_free, D]
        # Jacobi scaling: the unknowns are derivatives of different orders in SI units, so
        # their magnitudes differ by T^r; the scaled matrix has a unit diagonal.
        w = 1.0 / np.sqrt(np.diagonal(H_pp))
        _, y, info = scipy.linalg.lapack.dposv(H_pp * w[:, None] * w[None, :],
                                               rhs * w[:, None])
        if info != 0 or not np.all(np.isfinite(y)):
            msg = ('the problem is under-determined: the cost does not fix every free '
                   'derivative (fix more boundary derivatives, e.g. velocity, or add waypoints)')
            raise ConfigError(msg)
        d_free = y * w[:, None]
        d = np.concatenate((d_free, d_fixed))[template.inverse]  # [nv, D]
    else:
        d = d_fixed[template.inverse]
    d_segment = d[template.segment_vars]  # [S, 2k, D] real-time derivatives at both ends
    d_segment *= (times[:, None] ** template.time_exponent)[:, :, None]
    return M @ d_segment  # [S, 2k, D]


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
    msg = ('the problem is under-determined: the cost does not fix every free derivative '
           '(fix more boundary derivatives, e.g. velocity, or add waypoints)')
    raise ConfigError(msg)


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


def _save_problem(pattern: _Pattern, times: NDArray[np.float64], degree: int, k: int,
                  continuity: int, corridors: Sequence[Corridor],
                  bounds: DerivativeBounds | None) -> Path:
    """Write a failed problem to a temporary .npz so it can be reproduced; its path."""
    fd, name = tempfile.mkstemp(prefix='uav_synth_qp_failure_', suffix='.npz')
    os.close(fd)
    corridor_rows = np.array([(c.segment, c.half_width_m, c.samples) for c in corridors],
                             dtype=np.float64).reshape(-1, 3)
    bound_values = (np.array([np.nan, np.nan, 0.0]) if bounds is None else np.array(
        [bounds.velocity_mps if bounds.velocity_mps is not None else np.nan,
         bounds.acceleration_mps2 if bounds.acceleration_mps2 is not None else np.nan,
         bounds.samples_per_segment], dtype=np.float64))
    with open(name, 'wb') as handle:
        np.savez(handle, fixed=pattern.fixed, values=pattern.values, segment_times_s=times,
                 degree=degree, cost_derivative=k, continuity=continuity,
                 corridors=corridor_rows, bounds=bound_values)
    return Path(name)


def load_problem(path: str | Path) -> dict[str, object]:
    """Keyword arguments of :func:`solve_min_derivative` from a file the QP path saved."""
    with np.load(path) as data:
        fixed, values = data['fixed'], data['values']
        vertices = [Vertex({int(r): values[v, r] for r in np.flatnonzero(fixed[v])})
                    for v in range(fixed.shape[0])]
        corridors = tuple(Corridor(int(c[0]), float(c[1]), int(c[2])) for c in data['corridors'])
        velocity, acceleration, samples = data['bounds']
        bounds = None if samples == 0 else DerivativeBounds(
            None if np.isnan(velocity) else float(velocity),
            None if np.isnan(acceleration) else float(acceleration), int(samples))
        return {'vertices': vertices, 'segment_times_s': data['segment_times_s'],
                'degree': int(data['degree']), 'cost_derivative': int(data['cost_derivative']),
                'continuity': int(data['continuity']), 'corridors': corridors,
                'bounds': bounds}


def _solve_qp(pattern: _Pattern, times: NDArray[np.float64], degree: int, k: int,
              continuity: int, corridors: Sequence[Corridor], bounds: DerivativeBounds | None,
              solver: str) -> NDArray[np.float64]:
    """Coefficients [S, n+1, D] from qpsolvers with the named solver (all D at once)."""
    import qpsolvers  # only this path needs it; keeps the import of the fast path light

    if solver in REFUSED_SOLVERS:
        msg = f'solver={solver!r} is refused: {REFUSED_SOLVERS[solver]}; use clarabel or piqp'
        raise ConfigError(msg)
    if solver not in qpsolvers.available_solvers:
        msg = (f'solver={solver!r} is not available (installed: '
               f'{", ".join(sorted(qpsolvers.available_solvers))})')
        raise ConfigError(msg)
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
                   f'uav_synth.optimization.load_problem({str(path)!r}) and '
                   f'solve_min_derivative(..., solver={solver!r})')
            raise SolverError(msg) from exc
    status = str(solution.extras.get('status', 'unknown'))
    # Clarabel's reduced-accuracy optimum: kept if it passes the residual check below.
    almost = status.lower().startswith('almostsolved') and solution.x is not None
    if almost:
        logger.warning('solver %r stopped at reduced accuracy (%s)', solver, status)
    if (not solution.found or solution.x is None) and not almost:
        if 'infeasible' in status.lower():
            what = []
            if corridors:
                what.append('corridor(s) on segment(s) '
                            + ', '.join(str(c.segment) for c in corridors))
            if bounds is not None:
                what.append(f'bounds {bounds.by_order()}')
            msg = (f'no trajectory meets the inequality constraints ({"; ".join(what)}) '
                   f'together with the vertex constraints (solver {solver!r}: {status})')
            raise InfeasibleError(msg)
        path = _save_problem(pattern, times, degree, k, continuity, corridors, bounds)
        msg = (f'solver {solver!r} failed with status {status}; reproduce with '
               f'uav_synth.optimization.load_problem({str(path)!r}) and '
               f'solve_min_derivative(..., solver={solver!r})')
        raise SolverError(msg)
    x = np.asarray(solution.x, dtype=np.float64)
    residual = np.abs(A_all @ x - b_all).max(initial=0.0)
    if not np.isfinite(residual) or residual > 1e-5 * (1.0 + np.abs(b_all).max()):
        path = _save_problem(pattern, times, degree, k, continuity, corridors, bounds)
        msg = (f'solver {solver!r} returned a point that violates the equality constraints by '
               f'{residual:.3g}; reproduce with uav_synth.optimization.load_problem('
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


Vector3 = tuple[float, float, float]


def _check_vector3(value: object, field: str) -> None:
    if value is None:
        return
    ok = (isinstance(value, tuple) and len(value) == 3
          and all(isinstance(x, int | float) and math.isfinite(x) for x in value))
    require(ok, field, value, 'None (free) or a tuple of 3 finite numbers')


@dataclass(frozen=True)
class BoundaryCondition:
    """Derivatives fixed at the first or last waypoint; None leaves a derivative free.

    The default is rest (hovering: velocity, acceleration, jerk and yaw rate zero). A track
    cut from a long continuous flight starts moving: fix its velocity (``moving``) or leave
    everything free (``free``).
    """

    velocity_mps: Vector3 | None = (0.0, 0.0, 0.0)
    acceleration_mps2: Vector3 | None = (0.0, 0.0, 0.0)
    jerk_mps3: Vector3 | None = (0.0, 0.0, 0.0)
    yaw_rate_radps: float | None = 0.0

    def __post_init__(self) -> None:
        for name in ('velocity_mps', 'acceleration_mps2', 'jerk_mps3'):
            value = getattr(self, name)
            if isinstance(value, list | np.ndarray):
                value = tuple(float(x) for x in value)
                object.__setattr__(self, name, value)
            _check_vector3(value, name)
        rate = self.yaw_rate_radps
        require(rate is None or (isinstance(rate, int | float) and math.isfinite(rate)),
                'yaw_rate_radps', rate, 'None (free) or a finite number')

    @classmethod
    def rest(cls) -> BoundaryCondition:
        return cls()

    @classmethod
    def free(cls) -> BoundaryCondition:
        return cls(None, None, None, None)

    @classmethod
    def moving(cls, velocity_mps: ArrayLike, *, acceleration_mps2: ArrayLike | None = None,
               jerk_mps3: ArrayLike | None = None, yaw_rate_radps: float | None = None
               ) -> BoundaryCondition:
        """Fixed velocity; the other derivatives free unless given."""

        def vec(value: ArrayLike | None) -> Vector3 | None:
            if value is None:
                return None
            x, y, z = (float(c) for c in np.asarray(value, dtype=np.float64).reshape(3))
            return (x, y, z)

        return cls(vec(velocity_mps), vec(acceleration_mps2), vec(jerk_mps3), yaw_rate_radps)

    def position_constraints(self) -> dict[int, Vector3]:
        found = {Derivative.VELOCITY: self.velocity_mps,
                 Derivative.ACCELERATION: self.acceleration_mps2,
                 Derivative.JERK: self.jerk_mps3}
        return {int(k): v for k, v in found.items() if v is not None}


REST = BoundaryCondition()


@dataclass(frozen=True, eq=False)
class FlatTrajectory:
    """The flat outputs of a quadrotor: position (min snap) and yaw (min acceleration).

    Attributes:
        position: D=3 piecewise polynomial, world frame, m.
        yaw: D=1 piecewise polynomial, rad (unwrapped: may leave [-pi, pi]).
    """

    position: PiecewisePolynomial
    yaw: PiecewisePolynomial

    @property
    def duration_s(self) -> float:
        return self.position.duration_s

    @property
    def segment_times_s(self) -> NDArray[np.float64]:
        return self.position.segment_times_s

    def scaled_in_time(self, factor: float) -> FlatTrajectory:
        """The same path flown ``factor`` times slower (exact; see PiecewisePolynomial)."""
        return FlatTrajectory(self.position.scaled_in_time(factor),
                              self.yaw.scaled_in_time(factor))


def plan_flat_trajectory(waypoints_world: ArrayLike, segment_times_s: ArrayLike, *,
                         yaw_rad: ArrayLike | None = None, start: BoundaryCondition = REST,
                         end: BoundaryCondition = REST, corridors: Sequence[Corridor] = (),
                         bounds: DerivativeBounds | None = None, solver: str | None = None,
                         degree: int = 7, yaw_degree: int = 3) -> FlatTrajectory:
    """A minimum-snap position and minimum-acceleration yaw trajectory through waypoints.

    Args:
        waypoints_world: [M >= 2, 3] m, world frame; passed at the breakpoints.
        segment_times_s: [M-1] s, > 0 (see :func:`uav_synth.timing.allocate_segment_times`).
        yaw_rad: [M] yaw at every waypoint (unwrapped before planning), or None for yaw 0.
        start: Derivatives fixed at the first waypoint (default: rest).
        end: Derivatives fixed at the last waypoint (default: rest).
        corridors: Optional corridor constraints on the position.
        bounds: Optional per-axis velocity/acceleration bounds on the position.
        solver: qpsolvers solver for the position QP (default 'clarabel' when needed).
        degree: Position polynomial degree (7: min snap, k_r = 4).
        yaw_degree: Yaw polynomial degree (3: min acceleration, k_psi = 2).

    Raises:
        ConfigError, InfeasibleError, SolverError: as :func:`solve_min_derivative`.
    """
    try:
        points = np.asarray(waypoints_world, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        msg = f'waypoints_world must be numeric: {exc}'
        raise ConfigError(msg) from exc
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] < 2:
        msg = f'waypoints_world must have shape [M >= 2, 3], got {points.shape}'
        raise ConfigError(msg)
    if not np.isfinite(points).all():
        row = int(np.flatnonzero(~np.isfinite(points).all(axis=1))[0])
        msg = f'waypoints_world[{row}]={points[row].tolist()!r} is invalid: must be finite'
        raise ConfigError(msg)
    m = points.shape[0]
    times = _check_segment_times(segment_times_s, m - 1)
    require(isinstance(degree, int) and degree >= 1, 'degree', degree, 'an int >= 1')

    fixed = np.zeros((m, degree + 1), dtype=bool)
    values = np.zeros((m, degree + 1, 3))
    fixed[:, 0] = True
    values[:, 0] = points
    for vertex, condition in ((0, start), (m - 1, end)):
        for order, value in condition.position_constraints().items():
            fixed[vertex, order] = True
            values[vertex, order] = value
    position = _solve_pattern(_Pattern(fixed, values), times, cost_derivative=Derivative.SNAP,
                              degree=degree, continuity=None, corridors=corridors,
                              bounds=bounds, solver=solver, method='auto')

    if yaw_rad is None:
        yaw = np.zeros((m - 1, yaw_degree + 1, 1))
    else:
        try:
            angles = np.asarray(yaw_rad, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError) as exc:
            msg = f'yaw_rad must be numeric: {exc}'
            raise ConfigError(msg) from exc
        if angles.size != m or not np.isfinite(angles).all():
            msg = f'yaw_rad must hold {m} finite angles (one per waypoint), got {angles!r}'
            raise ConfigError(msg)
        require(isinstance(yaw_degree, int) and yaw_degree >= 2, 'yaw_degree', yaw_degree,
                'an int >= 2')
        yaw_fixed = np.zeros((m, yaw_degree + 1), dtype=bool)
        yaw_values = np.zeros((m, yaw_degree + 1, 1))
        yaw_fixed[:, 0] = True
        # Unwrapped so that a waypoint at +179 deg after one at -179 deg turns 2 deg, not 358.
        yaw_values[:, 0, 0] = angles
        # np.unwrap, without its generality (and overhead) in the hot path
        yaw_values[1:, 0, 0] -= (2.0 * math.pi) * np.cumsum(
            np.round(np.diff(angles) / (2.0 * math.pi)))
        for vertex, condition in ((0, start), (m - 1, end)):
            if condition.yaw_rate_radps is not None:
                yaw_fixed[vertex, 1] = True
                yaw_values[vertex, 1, 0] = condition.yaw_rate_radps
        yaw = _solve_pattern(_Pattern(yaw_fixed, yaw_values), times,
                             cost_derivative=Derivative.ACCELERATION, degree=yaw_degree,
                             continuity=None, corridors=(), bounds=None, solver=None,
                             method='auto')
    return FlatTrajectory(PiecewisePolynomial._trusted(position, times),
                          PiecewisePolynomial._trusted(yaw, times))


# ---------------------------------------------------------------------------------------------
# Batched planning: many problems of one shape in stacked numpy calls


def _solve_elimination_batch(fixed: NDArray[np.bool_], values: NDArray[np.float64],
                             times: NDArray[np.float64], k: int
                             ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """:func:`_solve_elimination` for B problems sharing one fixed pattern.

    Args:
        fixed: [M, k] bool, shared by the batch.
        values: [B, M, k, D] fixed values (SI; ignored where not fixed).
        times: [B, S] segment times, S = M - 1.
        k: The cost derivative (degree 2k-1).

    Returns:
        ``coefficients [B, S, 2k, D]`` and ``solved [B]`` (False where the reduced cost is not
        positive definite; those coefficients are NaN).

    Every candidate's numbers come from per-candidate slices of stacked LAPACK/BLAS calls and
    element-wise arithmetic, so a candidate's result does not depend on the rest of the batch.
    """
    count, segments = times.shape
    template = _elimination_template(segments, k, np.ascontiguousarray(fixed).tobytes())
    M, H_unit = _richter_unit_matrices(k, k)
    nv = (segments + 1) * k
    nf = template.free_count
    s = times[:, :, None] ** template.cost_exponent  # [B, S, 2k]
    H_all = H_unit * (s[:, :, :, None] * s[:, :, None, :])  # [B, S, 2k, 2k]
    # One scatter-add for the whole batch: candidate b owns the block [b * nv^2, (b+1) nv^2).
    target = (np.arange(count)[:, None] * (nv * nv) + template.target).reshape(-1)
    # With weights, bincount returns float64 (the numpy stubs say intp).
    H = cast(NDArray[np.float64],
             np.bincount(target, H_all.reshape(-1), minlength=count * nv * nv)).reshape(
        count, nv, nv)
    d_fixed = values[:, template.fixed_vertex, template.fixed_order]  # [B, nF, D] SI
    solved = np.ones(count, dtype=bool)
    if nf:
        H_pp = H[:, :nf, :nf]
        rhs = -_stacked_product(H[:, :nf, nf:], d_fixed)  # [B, nF_free, D]
        # Jacobi scaling as in _solve_elimination (unit diagonal).
        w = 1.0 / np.sqrt(np.diagonal(H_pp, axis1=1, axis2=2))  # [B, nF_free]
        scaled = H_pp * w[:, :, None] * w[:, None, :]
        b = rhs * w[:, :, None]
        try:
            np.linalg.cholesky(scaled)  # positive definiteness, as dposv checks it
        except np.linalg.LinAlgError:
            for i in range(count):
                try:
                    np.linalg.cholesky(scaled[i:i + 1])
                except np.linalg.LinAlgError:
                    solved[i] = False
        y = np.full_like(b, np.nan)
        if solved.all():
            y = cast(NDArray[np.float64], np.linalg.solve(scaled, b))  # stubs: floating
        elif solved.any():
            y[solved] = np.linalg.solve(scaled[solved], b[solved])
        solved &= np.isfinite(y).all(axis=(1, 2))
        d_free = y * w[:, :, None]
        d = np.concatenate((d_free, d_fixed), axis=1)[:, template.inverse]  # [B, nv, D]
    else:
        d = d_fixed[:, template.inverse]
    d_segment = d[:, template.segment_vars]  # [B, S, 2k, D] real-time derivatives at both ends
    d_segment *= (times[:, :, None] ** template.time_exponent)[:, :, :, None]
    return _stacked_product(M, d_segment), solved  # [B, S, 2k, D]


def _stacked_product(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """``a @ b`` for stacked [..., n, m] @ [..., m, p] as m element-wise multiply-adds.

    BLAS kernels for tiny matrices round differently depending on the operands' memory
    alignment, which depends on a problem's position in the batch; written out, a problem's
    result depends only on its own numbers.
    """
    out = a[..., :, 0, None] * b[..., 0, None, :]
    for j in range(1, a.shape[-1]):
        out += a[..., :, j, None] * b[..., j, None, :]
    return out


@dataclass(frozen=True, eq=False)
class FlatTrajectoryBatch:
    """B flat trajectories with the same number of segments (see plan_flat_trajectories).

    Attributes:
        position_coefficients: [B, S, 8, 3] (degree 7, world frame, m; polynomial storage).
        yaw_coefficients: [B, S, 4, 1] (degree 3, rad).
        segment_times_s: [B, S].
        solved: [B] bool; False where the reduced problem was not positive definite (the
            per-candidate :func:`plan_flat_trajectory` raises ConfigError there).
    """

    position_coefficients: NDArray[np.float64]
    yaw_coefficients: NDArray[np.float64]
    segment_times_s: NDArray[np.float64]
    solved: NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.segment_times_s.shape[0])

    def trajectory(self, index: int) -> FlatTrajectory:
        """Trajectory ``index`` as a :class:`FlatTrajectory`."""
        times = self.segment_times_s[index]
        return FlatTrajectory(
            PiecewisePolynomial._trusted(self.position_coefficients[index], times),
            PiecewisePolynomial._trusted(self.yaw_coefficients[index], times))


def plan_flat_trajectories(waypoints_world: ArrayLike, segment_times_s: ArrayLike, *,
                           yaw_rad: ArrayLike | None = None, start: BoundaryCondition = REST,
                           end: BoundaryCondition = REST,
                           start_velocity_mps: ArrayLike | None = None,
                           end_velocity_mps: ArrayLike | None = None) -> FlatTrajectoryBatch:
    """:func:`plan_flat_trajectory` for B problems of one shape, in stacked numpy calls.

    Minimum snap (degree 7) position and minimum acceleration (degree 3) yaw, equality
    constraints only (the elimination path); the result equals B calls of
    :func:`plan_flat_trajectory` to floating-point rounding.

    Args:
        waypoints_world: [B, M >= 2, 3] m.
        segment_times_s: [B, M-1] s, > 0.
        yaw_rad: [B, M] rad, or None for yaw 0.
        start: Which derivatives are fixed at the first waypoint, and their values (shared).
        end: Same for the last waypoint.
        start_velocity_mps: [B, 3] per-problem start velocities, replacing
            ``start.velocity_mps`` (which must then be fixed, i.e. not None).
        end_velocity_mps: Same for the end.

    Raises:
        ConfigError: Malformed shapes, non-finite values or non-positive times.
    """
    points = np.asarray(waypoints_world, dtype=np.float64)
    times = np.asarray(segment_times_s, dtype=np.float64)
    if points.ndim != 3 or points.shape[2] != 3 or points.shape[1] < 2:
        msg = f'waypoints_world must have shape [B, M >= 2, 3], got {points.shape}'
        raise ConfigError(msg)
    count, m = points.shape[:2]
    if times.shape != (count, m - 1):
        msg = f'segment_times_s must have shape {(count, m - 1)}, got {times.shape}'
        raise ConfigError(msg)
    if not (np.isfinite(points).all() and np.isfinite(times).all() and (times > 0).all()):
        msg = 'waypoints_world and segment_times_s must be finite, segment times > 0'
        raise ConfigError(msg)
    k = int(Derivative.SNAP)
    fixed = np.zeros((m, k), dtype=bool)
    values = np.zeros((count, m, k, 3))
    fixed[:, 0] = True
    values[:, :, 0] = points
    for vertex, condition, override, name in ((0, start, start_velocity_mps, 'start'),
                                              (m - 1, end, end_velocity_mps, 'end')):
        for order, value in condition.position_constraints().items():
            fixed[vertex, order] = True
            values[:, vertex, order] = value
        if override is not None:
            if condition.velocity_mps is None:
                msg = f'{name}_velocity_mps given but {name} leaves the velocity free'
                raise ConfigError(msg)
            velocity = np.asarray(override, dtype=np.float64)
            if velocity.shape != (count, 3) or not np.isfinite(velocity).all():
                msg = f'{name}_velocity_mps must be finite with shape {(count, 3)}'
                raise ConfigError(msg)
            values[:, vertex, Derivative.VELOCITY] = velocity
    position, solved = _solve_elimination_batch(fixed, values, times, k)

    yaw_k = int(Derivative.ACCELERATION)
    if yaw_rad is None:
        yaw = np.zeros((count, m - 1, 2 * yaw_k, 1))
    else:
        angles = np.asarray(yaw_rad, dtype=np.float64)
        if angles.shape != (count, m) or not np.isfinite(angles).all():
            msg = f'yaw_rad must be finite with shape {(count, m)}, got {angles.shape}'
            raise ConfigError(msg)
        yaw_fixed = np.zeros((m, yaw_k), dtype=bool)
        yaw_values = np.zeros((count, m, yaw_k, 1))
        yaw_fixed[:, 0] = True
        yaw_values[:, :, 0, 0] = angles
        # Unwrapped as in plan_flat_trajectory.
        yaw_values[:, 1:, 0, 0] -= (2.0 * math.pi) * np.cumsum(
            np.round(np.diff(angles, axis=1) / (2.0 * math.pi)), axis=1)
        for vertex, condition in ((0, start), (m - 1, end)):
            if condition.yaw_rate_radps is not None:
                yaw_fixed[vertex, 1] = True
                yaw_values[:, vertex, 1, 0] = condition.yaw_rate_radps
        yaw, yaw_solved = _solve_elimination_batch(yaw_fixed, yaw_values, times, yaw_k)
        solved &= yaw_solved
    return FlatTrajectoryBatch(position, yaw, times, solved)
