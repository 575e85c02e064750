"""The array kernels of self-scoring (:mod:`~uav_predict.self_scoring.online` and
:mod:`~uav_predict.self_scoring.recalibration`): Gaussian distances, a mixture's core,
discounted sums per group, and flat indexing into its per-step state.

They run on every matured forecast step of a frame (``tracks x N`` of them, each against every
mixture component), so they are written for few numpy calls and few temporaries.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import numpy as np

from uav_predict.errors import UavPredictError
from uav_predict.predictors.base import weighted_mean

#: A component belongs to a mixture's core when its weight is at least this share of the
#: heaviest component's.
CORE_WEIGHT_SHARE = 0.25


def core_components(weight: np.ndarray) -> np.ndarray:
    """``[..., K]`` bool: the components of each mixture (weights ``[..., K]``) that are
    substantial: at least :data:`CORE_WEIGHT_SHARE` of the heaviest one's weight."""
    # (the maximum over a components-first copy: a reduction along a short last axis is
    # slow in numpy, and so is a broadcast whose inner axis is short, as in shifted below)
    heaviest = (weight.max(axis=-1) if weight.size < 4096  # (small: the copy costs more)
                else np.ascontiguousarray(np.moveaxis(weight, -1, 0)).max(axis=0))
    return weight >= (CORE_WEIGHT_SHARE * heaviest)[..., None]


def shifted(mean: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """``mean [..., K, 2] + shift [..., 2]`` (each mixture's components moved alike), a new
    array, computed coordinate by coordinate."""
    out = np.empty(np.broadcast_shapes(mean.shape, (*shift.shape[:-1], 1, 2)))
    for d in (0, 1):
        np.add(mean[..., d], shift[..., d, None], out=out[..., d])
    return out


def scaled(cov: np.ndarray, factor: np.ndarray, out: np.ndarray) -> None:
    """``out = cov [..., 2, 2] * factor [...]``, entry by entry (see :func:`shifted`)."""
    for i in (0, 1):
        for j in (0, 1):
            np.multiply(cov[..., i, j], factor, out=out[..., i, j])


def component_scales(scales: np.ndarray, core: np.ndarray, is_filter: np.ndarray
                     ) -> np.ndarray:
    """``[..., K]`` each blend component's covariance scale, from ``scales [..., 3]`` (the
    model's core, the filter's, the model's tails: :meth:`Recalibration.scales`), the
    model's ``core [..., K]`` and ``is_filter [K]``."""
    return np.where(is_filter, scales[..., 1:2],
                    np.where(core, scales[..., :1], scales[..., 2:]))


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
                   weight: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For truths ``[D, 2]`` and their mixtures (``mean [D, K, 2]``, ``cov [D, K, 2, 2]``,
    ``weight [D, K]``): ``([D] squared Mahalanobis distance to the nearest core component,
    [D] posterior probability that the truth came from a component outside the core,
    [D, K] the core, [D, K] the squared distance to each component)``.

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
    return np.where(core, d2, np.inf).min(axis=1), outside, core, d2


def round_robin(group: np.ndarray, budget: int, turn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``([d] the items, of ``D`` with ``group`` ``[D]`` (e.g. camera * N + step, in track
    order), that a call scores: at most ``budget`` per group, the next ones after those of
    the group's last call (round robin), and the groups' turns after it)``. ``turn``: where
    each group's turn is (any shape, indexed flat by the group)."""
    if group.size <= budget:
        return np.arange(group.size), turn
    size = group.size
    one = (len(set(group.tolist())) == 1 if size <= 64  # (python: quicker for a frame's few)
           else group.min() == group.max())
    if one:  # one group (one camera, one step): integer arithmetic
        only = int(group[0])
        flat = turn.reshape(-1).copy()
        start = int(flat[only])
        flat[only] = (start + budget) % size
        return (np.array(sorted((start + j) % size for j in range(budget)), dtype=np.int64),
                flat.reshape(turn.shape))
    count = np.bincount(group)
    if count.max() <= budget:
        return np.arange(group.size), turn
    order = np.argsort(group, kind='stable')
    ordered = group[order]
    rank = np.empty(group.size, dtype=np.int64)
    rank[order] = np.arange(group.size) - np.searchsorted(ordered, ordered)
    flat = turn.reshape(-1).copy()
    keep = (rank - flat[group]) % count[group] < budget
    crowded = np.flatnonzero(count > budget)
    flat[crowded] = (flat[crowded] + budget) % count[crowded]
    return np.flatnonzero(keep), flat.reshape(turn.shape)


def recalibrated_blend(weight: np.ndarray, mean: np.ndarray, is_filter: np.ndarray,
                       tails: np.ndarray, point: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The weights and means of a blend (``weight [..., K]``, ``mean [..., K, 2]``;
    ``is_filter [K]``: the filter's component) after recalibration with ``tails [...]`` (the
    factor on the weight of the model's components outside its core), centred on the point
    forecast ``point [..., 2]``, and ``[..., K]`` the model's core (the covariances are
    scaled by the caller)."""
    core = core_components(np.where(is_filter, 0.0, weight))
    weight = np.where(core | is_filter, weight, weight * tails[..., None])
    weight /= np.einsum('...k->...', weight)[..., None]
    return weight, shifted(mean, point - weighted_mean(weight, mean)), core


def expert_points(weight: np.ndarray, mean: np.ndarray, one_hot: np.ndarray | None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """For a model forecast (``weight [B, N, K]``, ``mean [B, N, K, 2]``) whose components
    belong to experts ``one_hot`` (``[K, E]``, 1 where component ``k`` is expert ``e``'s;
    None: one expert): ``([B, N, K] each component's weight within its expert, [B, N, E, 2]
    each expert's point forecast)``. The sums over each expert's components are matrix
    products with ``one_hot``, coordinate by coordinate."""
    if one_hot is None:  # one expert: the model as it is
        return weight, weighted_mean(weight, mean)[:, :, None, :]
    total = weight @ one_hot  # [B, N, E]
    own = weight / (total @ one_hot.T)
    points = np.empty((*total.shape, 2))
    for d in (0, 1):
        np.matmul(own * mean[..., d], one_hot, out=points[..., d])
    return own, points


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
    by value, in closed form. ``values`` ``[V]`` with ``state`` ``[count]``, or ``[V, M]``
    with ``[count, M]``: ``M`` sums over the same groups at once."""
    discounted_together([(values, state)], groups, count, decay, ordered=ordered)


def discounted_together(sums: Sequence[tuple[np.ndarray, np.ndarray]], groups: np.ndarray,
                        count: int, decay: float, *, ordered: bool = False) -> None:
    """:func:`discounted` of several ``(values, state)`` pairs over the same ``groups`` and
    ``decay`` (each as on its own, the groups sorted out once)."""
    V = groups.shape[0]
    if V == 0:
        return
    powers = _powers(decay, V + 1)
    listed = groups.tolist() if V <= 64 else None  # (a frame's steps: python is quicker)
    distinct = len(set(listed)) if listed is not None else None
    if distinct == 1 or (distinct is None and groups.min() == groups.max()):
        only = int(groups[0])  # one group (one track, one camera): the common case
        for values, state in sums:
            state[only] = state[only] * powers[V] + powers[V - 1::-1] @ values
        return
    n = np.bincount(groups, minlength=count)
    if distinct == V or (distinct is None and n.max() == 1):  # one value per group
        for values, state in sums:
            state += 0.0  # (as the sums below: a group without values adds +0.0)
            state[groups] = state[groups] * powers[1] + (0.0 + values)
        return
    weight = powers[_exponents(listed) if listed is not None  # (by the rank in its group)
                    else _ranked_exponents(groups, n, ordered)]
    decayed = powers[n]
    for values, state in sums:  # each sum from +0.0, value by value in order
        if values.ndim == 1:
            np.multiply(state, decayed, out=state)
            state += np.bincount(groups, weights=values * weight, minlength=count)
        elif listed is not None:  # (a few values: one add.at for every column)
            added = np.zeros(state.shape)
            np.add.at(added, groups, values * weight[:, None])
            np.multiply(state, decayed[:, None], out=state)
            state += added
        else:  # (many: bincount, column by column, is quicker)
            weighted = values * weight[:, None]
            for m in range(values.shape[1]):
                column = state[:, m]
                np.multiply(column, decayed, out=column)
                column += np.bincount(groups, weights=weighted[:, m], minlength=count)


def _exponents(groups: list[int]) -> list[int]:
    """Each value's power of the decay in :func:`discounted`: the values after it in its
    group."""
    rank: list[int] = []
    seen: dict[int, int] = {}
    for g in groups:
        rank.append(seen.get(g, 0))
        seen[g] = rank[-1] + 1
    return [seen[g] - 1 - r for g, r in zip(groups, rank, strict=True)]


def _ranked_exponents(groups: np.ndarray, n: np.ndarray, ordered: bool) -> np.ndarray:
    """:func:`_exponents` of many values (``n``: the count of each group; ``ordered``: the
    groups are sorted)."""
    order = np.arange(groups.size) if ordered else np.argsort(groups, kind='stable')
    g = groups[order]
    first = np.searchsorted(g, np.arange(n.size))
    out = np.empty(groups.size, dtype=np.int64)
    out[order] = n[g] - 1 - (np.arange(groups.size) - first[g])
    return out


def flat_steps(array: np.ndarray, lead: int = 3) -> np.ndarray:
    """A ``[R, N, N, ...]`` state array (row, slot, step) as ``[R * N * N, ...]``, or with
    ``lead=2`` as ``[R * N, N, ...]`` (row, slot): one flat index gathers and writes faster
    than several. Always a view, so that writes through it land in ``array``."""
    if not array.flags.c_contiguous:
        raise ValueError('flat_steps needs a C-contiguous state array')
    return array.reshape(-1, *array.shape[lead:])


#: Draws per component for :func:`outside_hdr`.
HDR_DRAWS = 8


def hdr_draws(turn: int | np.ndarray, draws: int = HDR_DRAWS) -> np.ndarray:
    """``[draws, 2]`` standard-normal draws for call ``turn`` of :func:`outside_hdr` (``[T,
    draws, 2]`` for ``[T]`` turns): one in the middle of each equal-probability ring (radii
    at the chi(2) quantiles of ``(i + 1/2) / draws``, which makes the estimate exact for one
    Gaussian), on a golden-angle spiral turned by a low-discrepancy step per call (a fixed
    set of directions would bias it for elongated mixtures)."""
    radius, angle = _spiral(draws)
    turns = np.asarray(turn)
    angle = angle + (2.0 * math.pi * ((turns * math.sqrt(2.0)) % 1.0))[..., None]
    out = np.empty((*turns.shape, draws, 2))
    np.multiply(radius, np.cos(angle), out=out[..., 0])
    np.multiply(radius, np.sin(angle), out=out[..., 1])
    return out


@functools.cache
def _log_mass(draws: int) -> np.ndarray:
    """``[draws]`` the log mass below each of :func:`outside_hdr`'s sorted draws."""
    x = np.log((np.arange(draws) + 0.5) / draws)
    x.flags.writeable = False  # (shared by every call)
    return x


@functools.cache
def _spiral(draws: int) -> tuple[np.ndarray, np.ndarray]:
    """The radii and unturned angles of :func:`hdr_draws`."""
    i = np.arange(draws)
    radius = np.sqrt(-2.0 * np.log1p(-(i + 0.5) / draws))
    angle = i * math.pi * (3.0 - math.sqrt(5.0))
    radius.flags.writeable = angle.flags.writeable = False  # (shared by every call)
    return radius, angle


def outside_hdr(truth: np.ndarray, mean: np.ndarray, cov: np.ndarray, weight: np.ndarray,
                level: float, z: np.ndarray) -> np.ndarray:
    """``[D]`` bool: each truth (``[D, 2]``) lies outside its mixture's (``mean [D, K, 2]``,
    ``cov [D, K, 2, 2]``, ``weight [D, K]`` summing to 1) highest-density region of
    probability ``level``.

    As the evaluation's HDR coverage: the truth is outside when the mixture's mass at lower
    density than the truth's is at most ``1 - level``, estimated from the same draws ``z``
    (``[S, 2]`` standard normal, :func:`hdr_draws`, or ``[D, S, 2]``: each truth's own) of
    every component; per component, by
    placing the truth's density among its draws' in log mass, which is exact for one
    Gaussian (its log density is the log of its mass at lower density, up to a constant) and
    near it for few draws of a mixture."""
    D, K, _ = mean.shape
    S = z.shape[-2]
    zu, zv = (z[..., 0], z[..., 1]) if z.ndim == 2 else (z[:, None, :, 0], z[:, None, :, 1])
    a, b, c = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1]  # [D, K] each
    det = np.maximum(a * c - b * b, 1e-300)
    l11 = np.sqrt(a)  # the Cholesky factor, in closed form
    l21 = b / l11
    l22 = np.sqrt(np.maximum(c - l21 * l21, 1e-300))
    # the points, coordinate by coordinate: every component's draws, then the truth ([D, M]);
    # every array below is [D, K, M], the long axis last (numpy's inner loop runs along it)
    u = np.empty((D, K * S + 1))
    v = np.empty((D, K * S + 1))
    u[:, :-1] = (mean[..., 0, None] + l11[..., None] * zu).reshape(D, -1)
    v[:, :-1] = (mean[..., 1, None] + l21[..., None] * zu + l22[..., None] * zv).reshape(D, -1)
    u[:, -1], v[:, -1] = truth[:, 0], truth[:, 1]
    du = u[:, None, :] - mean[..., 0, None]
    dv = v[:, None, :] - mean[..., 1, None]
    term = du * du
    term *= (-0.5 * c / det)[..., None]
    du *= dv
    du *= (b / det)[..., None]
    term += du
    dv *= dv
    dv *= (-0.5 * a / det)[..., None]
    term += dv  # -d2 / 2
    # (a weightless component's log weight is -inf; explicit where: cheaper than errstate)
    log_weight = np.log(weight, out=np.full(weight.shape, -np.inf), where=weight != 0)
    term += (log_weight - 0.5 * np.log(det))[..., None]
    peak = term.max(axis=1, keepdims=True)  # [D, 1, M]
    term -= peak
    np.exp(term, out=term)
    log_density = np.log(term.sum(axis=1)) + peak[:, 0]  # [D, M], up to log(2 pi)
    # per component, the mass at lower density than the truth's: its draws sorted by density
    # (the j-th lowest holds the mass (j + 1/2) / S below it, exact for one Gaussian), the
    # truth's density placed among them in log mass, linearly (also exact for one Gaussian)
    drawn = np.sort(log_density[:, :-1].reshape(D, K, S), axis=2)
    x = _log_mass(S)
    truth_log = log_density[:, -1, None]  # [D, 1]
    hi = (drawn < truth_log[..., None]).sum(axis=2)  # [D, K], then clipped to 1 .. S - 1
    np.minimum(np.maximum(hi, 1, out=hi), S - 1, out=hi)
    at = np.arange(D * K).reshape(D, K) * S + hi  # into the flat draws
    flat = drawn.reshape(-1)
    y0, y1 = flat[at - 1], flat[at]
    slope = np.divide(x[hi] - x[hi - 1], y1 - y0, out=np.zeros(hi.shape), where=y1 > y0)
    log_below = x[hi - 1] + (truth_log - y0) * slope
    below = (np.exp(np.minimum(log_below, 0.0)) * weight).sum(axis=1)
    return below <= 1.0 - level


def classical_weight(weights: np.ndarray) -> np.ndarray:
    """``[B]`` the classical forecast's weight, the rest of the model experts' ``weights [B,
    E]``: never negative (where the model's weight saturates they can sum to 1 + 1 ulp, and a
    weight of -2e-16 has a NaN log)."""
    return np.maximum(1.0 - weights.sum(axis=1), 0.0)


def expert_groups(component_expert: np.ndarray | None, expert_names: Sequence[str] | None
                  ) -> tuple[np.ndarray | None, tuple[str, ...]]:
    """``(component_expert as [K] ints, or None for one expert; a name per expert)``
    (:class:`~uav_predict.self_scoring.online.SelfScoring`'s arguments, checked).

    Raises:
        UavPredictError: On experts not numbered ``0 .. E - 1``, or a name count that is
            not ``E``.
    """
    groups = None
    E = 1
    if component_expert is not None:
        groups = np.asarray(component_expert, dtype=np.int64)
        E = int(groups.max()) + 1 if groups.size else 0
        if groups.ndim != 1 or E < 1 or np.bincount(groups, minlength=E).min() == 0:
            msg = f'component_expert must number the experts 0 .. E - 1, got {groups}'
            raise UavPredictError(msg)
    names = (tuple(expert_names) if expert_names is not None
             else tuple(f'expert{e}' for e in range(E)))
    if len(names) != E:
        msg = f'{len(names)} expert names for {E} experts'
        raise UavPredictError(msg)
    return groups, names
