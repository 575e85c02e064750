"""Fast path of the minimum-derivative QP: elimination of the fixed vertex derivatives.

Richter et al. 2016: for degree 2k-1 the unknowns are the vertex derivatives ``0..k-1``
(shared between the two segments of an inner vertex, so continuity up to k-1 holds by
construction). The fixed ones are eliminated and one small Jacobi-scaled solve handles all D
dimensions at once (multi-RHS). See :mod:`uav_synth.mst.qp` for when this equals the optimum
of the problem as posed.

B problems that share one fixed pattern are solved together (:func:`_solve_elimination_batch`;
the single-problem form is its B = 1 call). Their element-wise work runs batch-last
(``[..., B]``) and a problem's numbers never depend on the rest of its batch.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import cast

import numpy as np
from numpy.typing import NDArray

from uav_common.errors import ConfigError
from uav_synth.mst.polynomial import derivative_factors, unit_cost_matrix
from uav_synth.mst.problem import UNDER_DETERMINED, _Pattern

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
    """Index bookkeeping of one problem shape (segments, k, fixed pattern), built once.

    Vertex derivatives are numbered ``v * k + r`` (vertex v, order r): the natural order.
    """

    k: int
    segments: int
    free_vars: NDArray[np.intp]  # [nf] the free vertex derivatives, natural order
    fixed_vars: NDArray[np.intp]  # [nF] the fixed ones
    inverse: NDArray[np.intp]  # [nv] position of every vertex derivative in (free, fixed)
    fixed_vertex: NDArray[np.intp]  # [nF] vertex of each fixed derivative
    fixed_order: NDArray[np.intp]  # [nF] its order
    segment_vars: NDArray[np.intp]  # [2k, S] vertex derivative of each end of each segment
    flat: NDArray[np.intp]  # [2k, 2k, S] index of each segment's terms in the [nv, nv] cost
    cost_exponent: tuple[float, ...]  # [2k] s = T^e: H_i = H_unit * s s'
    time_exponent: tuple[float, ...]  # [2k] tau-derivative = T^r * real-time derivative

    @property
    def free_count(self) -> int:
        return int(self.free_vars.size)


@lru_cache(maxsize=256)
def _elimination_template(segments: int, k: int, fixed_bytes: bytes) -> _EliminationTemplate:
    fixed = np.frombuffer(fixed_bytes, dtype=bool).reshape(segments + 1, k)
    nv = (segments + 1) * k
    flat_fixed = fixed.reshape(-1)
    free_vars, fixed_vars = np.flatnonzero(~flat_fixed), np.flatnonzero(flat_fixed)
    inverse = np.empty(nv, dtype=np.intp)
    inverse[np.concatenate((free_vars, fixed_vars))] = np.arange(nv)
    base = np.arange(segments)[None, :] * k
    segment_vars = np.concatenate((base + np.arange(k)[:, None],
                                   base + k + np.arange(k)[:, None]), axis=0)
    permuted = inverse[segment_vars]  # [2k, S], in the (free, fixed) order
    flat = permuted[:, None, :] * nv + permuted[None, :, :]
    r = [float(x) for x in range(k)] * 2
    for array in (free_vars, fixed_vars, inverse, segment_vars, flat):
        array.setflags(write=False)
    return _EliminationTemplate(
        k=k, segments=segments, free_vars=free_vars, fixed_vars=fixed_vars, inverse=inverse,
        fixed_vertex=fixed_vars // k, fixed_order=fixed_vars % k, segment_vars=segment_vars,
        flat=flat, cost_exponent=tuple(x + 0.5 - k for x in r),
        time_exponent=tuple(r))


@lru_cache(maxsize=32)
def _cost_target(segments: int, k: int, fixed_bytes: bytes, count: int) -> NDArray[np.intp]:
    """[2k * 2k * S * B] bincount index of ``H_all [2k, 2k, S, B]`` into ``H [nv, nv, B]``."""
    flat = _elimination_template(segments, k, fixed_bytes).flat
    target = (flat[..., None] * count + np.arange(count)).reshape(-1)
    target.setflags(write=False)
    return target


@lru_cache(maxsize=16)
def elimination_exponents(k: int) -> tuple[float, ...]:
    """The powers of the segment times that the elimination for cost derivative k uses."""
    return tuple(sorted({r + 0.5 - k for r in range(k)} | {float(r) for r in range(k)}))


@dataclass(frozen=True, eq=False)
class TimePowers:
    """Powers ``T^e`` of a batch's segment times, computed once for its position and yaw.

    Attributes:
        table: [E, S, B] one row per exponent.
        row: ``{exponent: row of table}``.
    """

    table: NDArray[np.float64]
    row: Mapping[float, int]

    def of(self, exponents: Sequence[float]) -> NDArray[np.float64]:
        """``[len(exponents), S, B]``: the rows of ``exponents``, in that order."""
        return self.table[[self.row[e] for e in exponents]]


def time_powers(times: NDArray[np.float64], exponents: Sequence[float]) -> TimePowers:
    """The powers ``exponents`` of segment times ``times [B, S]``, in one power call.

    The exponents are an array operand (never a Python scalar, for which numpy substitutes
    sqrt or a square), so every value is the same ``pow`` as in a per-exponent computation.
    """
    unique = np.array(sorted(set(exponents)), dtype=np.float64)
    table = np.ascontiguousarray((times[:, :, None] ** unique).transpose(2, 1, 0))  # [E, S, B]
    return TimePowers(table, {float(e): i for i, e in enumerate(unique.tolist())})


def _elimination_applicable(fixed: NDArray[np.bool_], degree: int, k: int,
                            continuity: int) -> bool:
    """Whether the fast path gives the optimum of the problem as posed (module docstring)."""
    if degree != 2 * k - 1 or not k - 1 <= continuity <= 2 * k - 2:
        return False
    if fixed[:, k:].any():
        return False
    # An inner vertex that fixes derivative r breaks continuity of 2k-1-r at the optimum.
    return not fixed[1:-1, 2 * k - 1 - continuity:k].any()


def _solve_elimination_batch(fixed: NDArray[np.bool_], values: NDArray[np.float64],
                             times: NDArray[np.float64], k: int, *,
                             powers: TimePowers | None = None
                             ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Elimination (module docstring) for B problems sharing one fixed pattern.

    Args:
        fixed: [M, k] bool, shared by the batch.
        values: [B, M, k, D] fixed values (SI; ignored where not fixed).
        times: [B, S] segment times, S = M - 1.
        k: The cost derivative (degree 2k-1).
        powers: :func:`time_powers` of ``times`` for at least :func:`elimination_exponents`
            of k (computed here when None).

    Returns:
        ``coefficients [B, S, 2k, D]`` and ``solved [B]`` (False where the reduced cost is not
        positive definite; those coefficients are NaN).

    Every candidate's numbers come from per-candidate slices of stacked LAPACK calls and
    element-wise arithmetic, so a candidate's result does not depend on the rest of the batch.
    The element-wise work runs batch-last (``[..., B]``), where numpy's inner loops are long.
    """
    count, segments = times.shape
    fixed_bytes = np.ascontiguousarray(fixed).tobytes()
    template = _elimination_template(segments, k, fixed_bytes)
    M, H_unit = _richter_unit_matrices(k, k)
    if powers is None:
        powers = time_powers(times, elimination_exponents(k))
    nv, nf = (segments + 1) * k, template.free_count
    s = powers.of(template.cost_exponent)  # [2k, S, B]
    H_all = H_unit[:, :, None, None] * (s[:, None] * s[None, :])  # [2k, 2k, S, B]
    # The cost in the (free, fixed) order, one scatter-add for the batch. An entry is 0 + the
    # terms of one or two segments; IEEE addition commutes and the leading +0 makes the sum
    # independent of their order.
    target = _cost_target(segments, k, fixed_bytes, count)
    # With weights, bincount returns float64 (the numpy stubs say intp).
    H = cast(NDArray[np.float64], np.bincount(target, H_all.reshape(-1),
                                              minlength=nv * nv * count)).reshape(nv, nv, count)
    # [nF, D, B] SI
    d_fixed = values.transpose(1, 2, 3, 0)[template.fixed_vertex, template.fixed_order]
    solved = np.ones(count, dtype=bool)
    if nf:
        y, w, solved = _solve_free(H, d_fixed, template)
        d_free = y * w[:, None, :]  # [nf, D, B]
        d = np.concatenate((d_free, d_fixed))[template.inverse]  # [nv, D, B]
    else:
        d = d_fixed[template.inverse]
    d_segment = d[template.segment_vars]  # [2k, S, D, B] real-time derivatives at both ends
    d_segment *= powers.of(template.time_exponent)[:, :, None, :]
    coefficients = _stacked_product(M, d_segment.reshape(2 * k, -1))  # [2k, S * D * B]
    coefficients = coefficients.reshape(2 * k, segments, -1, count).transpose(3, 1, 0, 2)
    return np.ascontiguousarray(coefficients), solved  # [B, S, 2k, D]


def _solve_free(H: NDArray[np.float64], d_fixed: NDArray[np.float64],
                template: _EliminationTemplate
                ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """The Jacobi-scaled free derivatives: ``(y [nf, D, B], w [nf, B], solved [B])``.

    ``H [nv, nv, B]`` is the cost in the (free, fixed) order (scaled in place),
    ``d_fixed [nF, D, B]`` the fixed derivatives; the free derivatives are ``y * w``.
    """
    nf, count = template.free_count, H.shape[2]
    H_pp = H[:nf, :nf]  # [nf, nf, B]
    if template.fixed_vars.size:
        rhs = -_stacked_product(H[:nf, nf:], d_fixed)  # [nf, D, B]
    else:
        rhs = np.zeros((nf, d_fixed.shape[1], count))
    # Jacobi scaling: the unknowns are derivatives of different orders in SI units, so their
    # magnitudes differ by T^r; the scaled matrix has a unit diagonal.
    diagonal = np.arange(nf)
    w = 1.0 / np.sqrt(H_pp[diagonal, diagonal])  # [nf, B]
    H_pp *= w[:, None, :]
    H_pp *= w[None, :, :]
    rhs *= w[:, None, :]
    scaled = np.ascontiguousarray(H_pp.transpose(2, 0, 1))  # [B, nf, nf] for LAPACK
    b = np.ascontiguousarray(rhs.transpose(2, 0, 1))  # [B, nf, D]
    solved = np.ones(count, dtype=bool)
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
    return y.transpose(1, 2, 0), w, solved


def _stacked_product(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """``a @ b`` over the first two axes: [n, m, ...] @ [m, p, ...] as m multiply-adds.

    Batch-last: the trailing axes (the batch, if any) are element-wise and have the same
    shape in ``a`` and ``b``. BLAS kernels for tiny matrices round differently depending on
    the operands' memory alignment, which depends on a problem's position in the batch;
    written out, a problem's result depends only on its own numbers (and equals the sum
    ``a[:, 0] b[0] + a[:, 1] b[1] + ...`` in that order).
    """
    out = a[:, 0, None] * b[None, 0]
    for j in range(1, a.shape[1]):
        out += a[:, j, None] * b[None, j]
    return out


def _solve_elimination(pattern: _Pattern, times: NDArray[np.float64], k: int
                       ) -> NDArray[np.float64]:
    """Coefficients [S, 2k, D] by elimination: the B = 1 call of the batched solve.

    Raises:
        ConfigError: The reduced cost is not positive definite (under-determined problem).
    """
    coefficients, solved = _solve_elimination_batch(
        pattern.fixed[:, :k], pattern.values[None, :, :k], times[None], k)
    if not solved[0]:
        raise ConfigError(UNDER_DETERMINED)
    return coefficients[0]
