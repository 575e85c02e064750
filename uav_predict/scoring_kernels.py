"""The array kernels of :mod:`uav_predict.self_scoring`: Gaussian distances, a mixture's
core, discounted sums per group, and flat indexing into its per-step state.

They run on every matured forecast step of a frame (``tracks x N`` of them, each against every
mixture component), so they are written for few numpy calls and few temporaries.
"""

from __future__ import annotations

import numpy as np

#: A component belongs to a mixture's core when its weight is at least this share of the
#: heaviest component's.
CORE_WEIGHT_SHARE = 0.25


def core_components(weight: np.ndarray) -> np.ndarray:
    """``[..., K]`` bool: the components of each mixture (weights ``[..., K]``) that are
    substantial: at least :data:`CORE_WEIGHT_SHARE` of the heaviest one's weight."""
    return weight >= CORE_WEIGHT_SHARE * weight.max(axis=-1, keepdims=True)


def gaussian_distance_sq(point: np.ndarray, mean: np.ndarray, cov: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """``([...] squared Mahalanobis distance, [...] determinant)`` of ``[..., 2]`` points
    under 2-D Gaussians (``mean [..., 2]``, ``cov [..., 2, 2]``, symmetric), in closed form;
    a degenerate covariance gives a large finite distance, never an error (online use)."""
    diff = point - mean
    x, y = diff[..., 0], diff[..., 1]
    a, b, c = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1]
    det = a * c  # (in place from here: these run on every matured step's components)
    det -= b * b
    np.maximum(det, 1e-300, out=det)
    d2 = c * x
    d2 *= x
    term = b * x
    term *= y
    term *= 2.0
    d2 -= term
    np.multiply(a, y, out=term)
    term *= y
    d2 += term
    d2 /= det
    return d2, det


def core_distance(truth: np.ndarray, mean: np.ndarray, cov: np.ndarray,
                   weight: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For truths ``[D, 2]`` and their mixtures (``mean [D, K, 2]``, ``cov [D, K, 2, 2]``,
    ``weight [D, K]``): ``([D] squared Mahalanobis distance to the nearest core component,
    [D] posterior probability that the truth came from a component outside the core,
    [D, K] the core)``.

    The highest-density region of a heavy-tailed mixture (light, wide components for label
    jumps) or of an ensemble (members whose cores sit apart) is close to the union of its
    substantial components' regions, not the moment-matched Gaussian's: a truth within 2σ of
    one of them is within it."""
    d2, det = gaussian_distance_sq(truth[:, None, :], mean, cov)  # [D, K] each
    core = core_components(weight)
    # densities relative to the nearest live component's exp(-d2 / 2), in which that
    # component's term is positive and one that underflows is negligible next to it (no
    # logs: exp and log of [D, K] arrays were much of this function's time)
    d2_live = np.where(weight > 0, d2, np.inf)
    density = d2_live - d2_live.min(axis=1, keepdims=True)
    density *= -0.5
    np.exp(density, out=density)
    density *= weight
    density /= np.sqrt(det, out=det)  # (det is not needed after this)
    outside = np.where(core, 0.0, density).sum(axis=1) / density.sum(axis=1)
    return np.where(core, d2, np.inf).min(axis=1), outside, core


_POWER_TABLES: dict[float, np.ndarray] = {}


def _powers(decay: float, count: int) -> np.ndarray:
    """``decay ** arange(m)`` for some ``m >= count`` (cached per decay: indexing the table
    is several times faster than a power of every element)."""
    table = _POWER_TABLES.get(decay)
    if table is None or table.size < count:
        if len(_POWER_TABLES) >= 64:  # a few decays per process in practice: stay bounded
            _POWER_TABLES.clear()
        size = max(count, 256, 0 if table is None else 2 * table.size)
        table = _POWER_TABLES[decay] = decay ** np.arange(size)
    return table


def discounted(values: np.ndarray, groups: np.ndarray, count: int, decay: float,
                state: np.ndarray, *, ordered: bool = False) -> None:
    """``state[g] = decay**n * state[g] + sum_i decay**(n - 1 - i) * values_i`` for every
    group ``g`` over its ``n`` values in order (``groups``: ``[V]`` ints < ``count``;
    ``ordered``: they are already sorted): the recursion ``s = decay * s + v`` applied value
    by value, in closed form."""
    if values.size == 0:
        return
    powers = _powers(decay, values.size + 1)
    if groups.min() == groups.max():  # one group (one track, one camera): the common case
        only, size = int(groups[0]), values.size
        state[only] = state[only] * powers[size] + float(values @ powers[size - 1::-1])
        return
    order = slice(None) if ordered else np.argsort(groups, kind='stable')
    g = groups[order]
    first = np.searchsorted(g, np.arange(count))
    n = np.bincount(groups, minlength=count)
    position = np.arange(values.size) - first[g]  # rank within its group
    np.multiply(state, powers[n], out=state)
    state += np.bincount(g, weights=values[order] * powers[n[g] - 1 - position],
                         minlength=count)


def flat_steps(array: np.ndarray, lead: int = 3) -> np.ndarray:
    """A ``[R, N, N, ...]`` state array (row, slot, step) as ``[R * N * N, ...]``, or with
    ``lead=2`` as ``[R * N, N, ...]`` (row, slot): one flat index gathers and writes faster
    than several. Always a view, so that writes through it land in ``array``."""
    if not array.flags.c_contiguous:
        raise ValueError('flat_steps needs a C-contiguous state array')
    return array.reshape(-1, *array.shape[lead:])
