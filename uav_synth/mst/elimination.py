"""Fast path of the minimum-derivative QP: elimination of the fixed vertex derivatives.

Richter et al. 2016: for degree 2k-1 the unknowns are the vertex derivatives ``0..k-1``
(shared between the two segments of an inner vertex, so continuity up to k-1 holds by
construction). The fixed ones are eliminated and one small Jacobi-scaled solve handles all D
dimensions at once (multi-RHS). See :mod:`uav_synth.mst.qp` for when this equals the optimum
of the problem as posed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import cast

import numpy as np
from numpy.typing import NDArray

from uav_synth.errors import ConfigError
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


def _solve_elimination_batch(fixed: NDArray[np.bool_], values: NDArray[np.float64],
                             times: NDArray[np.float64], k: int
                             ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Elimination (module docstring) for B problems sharing one fixed pattern.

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
        # Jacobi scaling: the unknowns are derivatives of different orders in SI units, so
        # their magnitudes differ by T^r; the scaled matrix has a unit diagonal.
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
