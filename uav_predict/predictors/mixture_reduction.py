"""Moment-preserving reduction of Gaussian-mixture forecasts to a few components (Runnalls).

:func:`reduce_mixture` turns every step's mixture of a :class:`Prediction` into one of at
most ``components`` Gaussians by Runnalls' greedy pairwise merging (A. R. Runnalls,
"Kullback-Leibler approach to Gaussian mixture reduction", IEEE Trans. AES 43(3), 2007):
zero-weight components (padding) are dropped first, then, while more than ``components``
are left, the pair ``(i, j)`` with the smallest upper bound on the Kullback-Leibler
divergence the merge adds,

    B(i, j) = 0.5 [(w_i + w_j) log det P_ij - w_i log det P_i - w_j log det P_j],

is replaced by the one Gaussian of the same weight, mean and covariance (``P_ij``: the
pair's moment-matched covariance). Every merge keeps the pair's first two moments, so the
whole mixture's weight sum, mean and covariance are those of the input (to rounding), and
the point forecast and the moment-matched ellipses do not change.

Vectorised over all ``B x N`` mixtures of a batch (no Python loop over tracks or steps; one
loop iteration per merge); each mixture's result depends on that mixture only, so a track
reduces the same in a batch of one as in a frame of a hundred. ROS-free.
"""

from __future__ import annotations

import numpy as np

from uav_predict.predictors.base import Prediction

#: Components per step of a published forecast by default (``answer_components``): the full
#: mixture, since the reduction of a 100-track frame costs more CPU time than the smaller
#: answer saves (docs/ROS_INTERFACE.md, "Measured effect of compact answers").
DEFAULT_ANSWER_COMPONENTS = 0
#: ``answer_components`` value that keeps the full mixture.
FULL_MIXTURE = 0
#: Largest ``answer_components`` accepted (a bound for the parameter's range).
MAX_ANSWER_COMPONENTS = 100
#: Smallest determinant used in a log (a degenerate covariance must not give NaN costs).
_TINY_DET = np.finfo(float).tiny
_TINY_DET32 = np.finfo(np.float32).tiny


def reduce_mixture(prediction: Prediction, components: int) -> Prediction:
    """``prediction`` with each step's mixture reduced to at most ``components`` Gaussians
    (see the module docstring); the same object when it has no more components than that or
    ``components`` is :data:`FULL_MIXTURE` (0).

    The kept components are in their input order (a merged pair sits where its first
    member was); a step with fewer positive-weight components than ``components`` keeps
    zero-weight ones after them, so every step of the result has
    ``min(K, components)`` components.

    Raises:
        ValueError: If ``components`` is negative.
    """
    if components < 0:
        msg = f'components={components} is invalid: must be >= 0 (0: the full mixture)'
        raise ValueError(msg)
    B, N, K = prediction.weight.shape
    if components == FULL_MIXTURE or components >= K:
        return prediction
    M = B * N
    weight = np.asarray(prediction.weight, dtype=float).reshape(M, K)
    mean = np.asarray(prediction.mean_px, dtype=float).reshape(M, K, 2)
    cov = np.asarray(prediction.cov_px2, dtype=float).reshape(M, K, 2, 2)
    out_weight, out_mean, out_cov = (np.empty((M, components)), np.empty((M, components, 2)),
                                     np.empty((M, components, 2, 2)))
    chunk = max(1, _CHUNK_ELEMENTS // K)
    for start in range(0, M, chunk):
        part = slice(start, start + chunk)
        state = _Mixtures(weight[part], mean[part], cov[part])
        need = state.active.sum(axis=0) - components
        for merge in range(int(need.max(initial=0))):
            rows = np.flatnonzero(need > merge)
            state.merge_cheapest(rows, every=rows.size == need.size)
        out_weight[part], out_mean[part], out_cov[part] = state.compacted(components)
    return Prediction(out_mean.reshape(B, N, components, 2),
                      out_cov.reshape(B, N, components, 2, 2),
                      out_weight.reshape(B, N, components))


#: The rows of :class:`_Mixtures` ``params``: weight, mean u and v, covariance uu, uv, vv;
#: of its ``weighted`` (the cost's inputs) the same weight and mean, then ``w P`` (uu, uv, vv)
#: and ``w log det P``.
_W, _MU, _MV, _UU, _UV, _VV = range(6)
_MEAN, _COV = slice(1, 3), slice(3, 6)
_WLD = 6
#: The factors of the spread ``d d^T`` (uu, uv, vv) from ``d = (du, dv)``.
_LEFT, _RIGHT = np.array([0, 0, 1]), np.array([0, 1, 1])
#: Mixtures reduced together at most: the cost temporaries (``[K, M]`` float32) then stay
#: within about 100 kB, below the allocator's threshold for fresh pages (beyond it every
#: temporary costs page faults, several times the arithmetic).
_CHUNK_ELEMENTS = 26_000


class _Mixtures:
    """``M`` mixtures of ``K`` 2D Gaussians: ``params [6, K, M]`` (float64), the cost
    inputs ``weighted [7, K, M]`` (float32: the costs only choose the pairs, the merges are
    made in float64), which components are left (``active [K, M]``) and the merge cost of
    each pair (``cost [M, P + 1]``: the pairs ``i < j`` in row-major order, then an
    always-infinite one for a component with itself).

    The mixtures are the last axis, so every operation runs its inner loop along ``M``,
    not along a handful of components."""

    def __init__(self, weight: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> None:
        M, K = weight.shape
        p = self.params = np.empty((6, K, M))
        p[_W] = weight.T
        p[_MU], p[_MV] = mean[..., 0].T, mean[..., 1].T
        p[_UU], p[_VV] = cov[..., 0, 0].T, cov[..., 1, 1].T
        np.add(cov[..., 0, 1].T, cov[..., 1, 0].T, out=p[_UV])
        p[_UV] *= 0.5  # (exact for a symmetric input)
        self.weighted = _weighted(p)
        self.active = p[_W] > 0
        first, second = np.triu_indices(K, 1)
        self.first, self.second = first, second
        self.pair = np.full((K, K), first.size, dtype=np.int64)  # the diagonal: the inf pair
        self.pair[first, second] = self.pair[second, first] = np.arange(first.size)
        self.cost = np.empty((M, first.size + 1), dtype=np.float32)
        self.cost[:, -1] = np.inf
        c = self.weighted
        if first.size * M <= _CHUNK_ELEMENTS:  # few mixtures: every pair in one go
            pairs = _merge_cost(c[:, first], c[:, second])
            pairs[~(self.active[first] & self.active[second])] = np.inf
            self.cost[:, :-1] = pairs.T
            return
        start = 0
        for k in range(K - 1):  # one component against the later ones: a block of pairs
            block = _merge_cost(c[:, k:k + 1], c[:, k + 1:])  # [K - 1 - k, M]
            block[~(self.active[k] & self.active[k + 1:])] = np.inf
            self.cost[:, start:start + K - 1 - k] = block.T
            start += K - 1 - k

    def merge_cheapest(self, rows: np.ndarray, every: bool) -> None:
        """Merge the cheapest pair of each mixture ``rows`` (``every``: they are all of
        them, in order) into its first member, drop the second, and update the costs of the
        merged component."""
        K, M = self.active.shape
        block: np.ndarray | slice = slice(None) if every else rows
        cheapest = self.cost[block, :-1].argmin(axis=1)  # the first of a tie
        i, j = self.first[cheapest], self.second[cheapest]  # i < j
        # (flat indices: several times faster than indexing two axes)
        at_i, at_j = i * M + rows, j * M + rows
        params = self.params.reshape(6, K * M)
        one, two = params.take(at_i, axis=1), params.take(at_j, axis=1)  # [6, R]
        total = one[_W] + two[_W]
        b = two[_W] / total
        d = two[_MEAN] - one[_MEAN]
        # written as moves from the first: identical components merge exactly
        one[_COV] += b * (two[_COV] - one[_COV]) + ((one[_W] / total) * b) * (
            d[_LEFT] * d[_RIGHT])
        one[_MEAN] += b * d
        one[_W] = total
        params[:, at_i] = one
        params[_W, at_j] = 0.0
        self.active.reshape(-1)[at_j] = False
        merged = _weighted(one)
        self.weighted.reshape(7, K * M)[:, at_i] = merged
        new = _merge_cost(merged[:, None], self.weighted[:, :, block])  # [K, R]
        new[~self.active[:, block]] = np.inf
        width = self.cost.shape[1]
        cost = self.cost.reshape(-1)
        cost[(rows * width + self.pair[:, i]).ravel()] = new.ravel()
        cost[rows * width + width - 1] = np.inf  # (the merged one with itself, just written)
        cost[(rows * width + self.pair[:, j]).ravel()] = np.inf

    def compacted(self, components: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``[M, C]`` weights, ``[M, C, 2]`` means and ``[M, C, 2, 2]`` covariances of the
        first ``C = components`` components left (in input order) of every mixture."""
        order = np.argsort(~self.active, axis=0, kind='stable')[:components]  # [C, M]
        kept = np.take_along_axis(self.params, order[None], axis=1).transpose(0, 2, 1)
        uv = kept[_UV]
        cov = np.stack([np.stack([kept[_UU], uv], axis=-1),
                        np.stack([uv, kept[_VV]], axis=-1)], axis=-2)
        left = np.take_along_axis(self.active, order, axis=0).T
        return (np.where(left, kept[_W], 0.0), np.stack([kept[_MU], kept[_MV]], axis=-1),
                cov)


def _weighted(p: np.ndarray) -> np.ndarray:
    """The float32 cost inputs ``[7, ...]`` of the params ``p [6, ...]``."""
    out = np.empty((7, *p.shape[1:]), dtype=np.float32)
    out[:_UU] = p[:_UU]
    out[_COV] = p[_W] * p[_COV]
    det = p[_UU] * p[_VV] - p[_UV] * p[_UV]
    out[_WLD] = p[_W] * np.log(np.maximum(det, _TINY_DET))
    return out


def _merge_cost(one: np.ndarray, other: np.ndarray) -> np.ndarray:
    """Twice Runnalls' ``B(i, j)`` of the components ``one`` and ``other`` (``[7, ...]``
    cost inputs, broadcast), from the pair's weighted covariance ``Q = w_i P_i + w_j P_j +
    (w_i w_j / w) d d^T = w P_ij``: ``w log det(Q / w) - w_i log det P_i - w_j log det P_j``.
    Symmetric in its arguments to the last bit; not finite where both weights are 0 (the
    callers mask those)."""
    total = one[_W] + other[_W]
    with np.errstate(divide='ignore', invalid='ignore', over='ignore', under='ignore'):
        c = (one[_W] * other[_W]) / total
        d = other[_MEAN] - one[_MEAN]
        q = (one[_COV] + other[_COV]) + c * (d[_LEFT] * d[_RIGHT])
        det = np.maximum(q[0] * q[2] - q[1] * q[1], _TINY_DET32) / (total * total)
        return total * np.log(det) - (one[_WLD] + other[_WLD])
