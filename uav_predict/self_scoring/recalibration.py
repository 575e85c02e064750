"""Per-camera covariance recalibration of the self-scored forecast
(:class:`uav_predict.self_scoring.online.SelfScoring`), from the realised errors of its
matured steps.

**Each expert on its own.** The model's components and the filter's Gaussian are
recalibrated apart, each on its own forecasts, whatever its weight in the blend. Per camera
and step, the ``2σ`` quantile of the truth's realised squared Mahalanobis distance is
tracked by stochastic approximation, for the model under its
unscaled mixture's core (its components of at least a quarter of the heaviest one's
weight: they set the highest-density region of a heavy-tailed mixture) and for the
filter under its Gaussian; each expert's covariances of that step are scaled by the ratio
of its quantile to the chi-square one (``q / 6.18``, clipped to ``scale_bounds``), once the
step has ``min_calibration`` matured forecasts. So regions too wide on precise labels shrink
and too narrow ones on stuttering labels grow. (Calibrating the blend's core as one, the
nearest core component of either expert, let a blend's weights decide whose spread was
calibrated, and over-covered where the two disagree: docs/RESULTS.md.) Only truths that
came from the model's core count for its quantile; the light components outside it (its
label-jump tails) get their weight scaled by how often truths came from them (their
posterior responsibility within the model's mixture) against how often the mixture said
they would, so tails that never happen, as on exact labels, fade. Neither changes the
point forecast (the means are shifted back to it).

**The blend's highest-density region.** Calibrating the pieces does not calibrate the
whole: the forecast's ``2σ`` highest-density region is one density level set of the blend,
and where the model's tails hold more than the region leaves out, it reaches far into them
and holds nearly every truth near the core. Calibrating the tails on their own truths left
it too small (a ``2σ`` region holds only part of a light component's own ``2σ`` ellipse),
and a factor on all of the blend's covariances shrank the core with it (the ``1σ`` regions
then held far too little). So, per camera and step, a factor on the spread of the model's
tails is tracked by the same stochastic approximation, from whether each truth lies inside
the ``2σ`` highest-density region of its forecast as it would be made now
(:func:`~uav_predict.self_scoring.kernels.outside_hdr`: the evaluation's test, on a few fixed
draws per component), each truth counting by the tails' share of the blend's mass (up to
the ``1 - 0.9545`` the region leaves out: where the filter or the core holds nearly all of
it, the tails cannot move the region, and the experts' own calibration holds).

With many tracks on one camera, a call tests at most ``hdr_per_call`` matured steps against
their region, tracks and steps taking turns (the costliest test; a slowly moving correction
needs few).

**Applied in batches.** Nothing in self-scoring reads this state but the answers, so
:meth:`Recalibration.score` keeps its calls and applies them when the state is next read,
all the calls since then together (a replay reads it only where it answers, or asks for the
state as it was at a point with :meth:`Recalibration.mark` and reads it later): each call's
counts in turn, as one call at a time would, but the distances of all of them in one batch,
and the region tests of different steps and cameras together (a test reads only the spread
factor of its own camera and step, so only the tests of one (camera, step) wait for each
other: :mod:`~uav_predict.self_scoring.pending`). The results are those of one call at a time,
to the bit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from uav_predict.predictors.base import weighted_mean
from uav_predict.self_scoring.config import SelfScoringConfig
from uav_predict.self_scoring.kernels import (
    component_scales,
    core_distance,
    discounted,
    hdr_draws,
    outside_hdr,
    recalibrated_blend,
    round_robin,
    scaled,
)
from uav_predict.self_scoring.pending import (
    Mark,
    Pending,
    Snapshots,
    Tested,
    TestsFound,
    tests_in_rounds,
)

#: The probability of a 2σ region of a 2-D Gaussian, and its chi-square (2 dof) quantile.
LEVEL = 0.954499736
CHI2_2SIGMA = -2.0 * math.log(1.0 - LEVEL)

#: Most :meth:`Recalibration.score` calls kept before they are applied (a bound on memory).
MAX_PENDING = 1024


class Recalibration:
    """Per camera and forecast step: each expert's covariance scale, the factor on the weight
    of the model's components outside its core, and the factor on their spread (module
    docstring).

    Args:
        horizon: Steps ``N`` of every forecast.
        config: The self-scoring settings (``recalibrate``, ``min_calibration``,
            ``calibration_rate``, ``hdr_per_call``, ``scale_bounds``).
        decay: Discount per matured step of the tails' counts.
    """

    def __init__(self, horizon: int, config: SelfScoringConfig, decay: float) -> None:
        self.horizon = N = horizon
        self.config = config
        self.decay = decay
        # [2, C, N] the log quantiles of the model's core and of the filter's Gaussian
        self._log_quantiles = np.zeros((2, 0, N))
        self._log_tail_spread = np.zeros((0, N))  # the tails' spread factor, for the HDR
        self._matured = np.zeros((0, N), dtype=np.int64)
        # [C, N, 2] discounted truths from outside the core, and predicted weight outside it
        self._tail = np.zeros((0, N, 2))
        self._hdr_turn = np.zeros(0, dtype=np.int64)  # whose turn for the region test
        self._hdr_calls = 0  # turns the region test's draws
        self._tails: np.ndarray | None = None  # :meth:`_tail_table` until the tails change
        self._pending: list[Pending | Mark] = []  # :meth:`score` calls not applied, marks
        self._calls = 0  # of them, calls
        self._marks = 0  # marks handed out
        self._marked: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # resolved, not read

    def add_camera(self) -> None:
        """Room for one more camera, uncalibrated."""
        self.flush()
        N, start = self.horizon, math.log(CHI2_2SIGMA)
        self._log_quantiles = np.concatenate([self._log_quantiles, np.full((2, 1, N), start)],
                                             axis=1)
        self._log_tail_spread = np.vstack([self._log_tail_spread, np.zeros((1, N))])
        self._matured = np.vstack([self._matured, np.zeros((1, N), dtype=np.int64)])
        self._tail = np.vstack([self._tail, np.zeros((1, N, 2))])
        self._hdr_turn = np.append(self._hdr_turn, 0)
        self._tails = None

    def scales(self, cams: np.ndarray) -> np.ndarray:
        """``[B, N, 3]`` covariance scale per step of the model's core components, of the
        filter's and of the model's other components (its tails: the core's times the
        factor from the blend's region); 1 until calibrated, or without ``recalibrate``."""
        self.flush()
        return self._scale_table()[cams]

    def tail_factors(self, cams: np.ndarray) -> np.ndarray:
        """``[B, N]`` factor on the weight of the model's components outside its mixture's
        core: the realised share of truths from outside it over the predicted share (1 until
        calibrated, or without ``recalibrate``; within ``scale_bounds``)."""
        self.flush()
        return self._tail_table()[cams]

    def mark(self, cams: np.ndarray) -> int:
        """A handle on :meth:`tail_factors` and :meth:`scales` at ``cams [B]`` as they are
        after the :meth:`score` calls so far, to read with :meth:`marked` (the calls are
        then applied with later ones)."""
        handle, self._marks = self._marks, self._marks + 1
        if self._calls:
            self._pending.append(Mark(handle, np.asarray(cams, dtype=np.int64)))
        else:
            self._marked[handle] = (self._tail_table()[cams], self._scale_table()[cams])
        return handle

    def marked(self, handle: int) -> tuple[np.ndarray, np.ndarray]:
        """``(tail factors [B, N], scales [B, N, 3])`` of a :meth:`mark` (read once)."""
        if handle not in self._marked:
            self.flush()
        return self._marked.pop(handle)

    def _scale_table(self) -> np.ndarray:
        """:meth:`scales` of every camera, ``[C, N, 3]``."""
        return self._scales(self._log_quantiles[0], self._log_quantiles[1],
                            self._log_tail_spread, self._matured)

    def _scales(self, core: np.ndarray, filter_quantile: np.ndarray, tail_spread: np.ndarray,
                matured: np.ndarray) -> np.ndarray:
        """``[..., 3]`` the scales of :meth:`scales` from the log quantiles of the core and
        the filter, the tails' log spread factor and the matured counts (``[...]`` each)."""
        c = self.config
        if not c.recalibrate:
            return np.ones((*matured.shape, 3))
        log_q = np.stack([core, filter_quantile, core + tail_spread], axis=-1)
        low, high = c.scale_bounds  # (minimum of maximum: np.clip's values, fewer calls)
        scale = np.minimum(np.maximum(np.exp(log_q) / CHI2_2SIGMA, low), high)
        return np.where(matured[..., None] >= c.min_calibration, scale, 1.0)

    def _tail_table(self) -> np.ndarray:
        """:meth:`tail_factors` of every camera, ``[C, N]`` (kept until the tails' counts
        change: the region test and the next forecast read the same one; read only)."""
        if self._tails is None:
            self._tails = self._tail_factors(self._tail, self._matured)
            self._tails.flags.writeable = False
        return self._tails

    def _tail_factors(self, tail: np.ndarray, matured: np.ndarray) -> np.ndarray:
        """``[...]`` the factors of :meth:`tail_factors` from the tails' counts ``[..., 2]``
        and the matured counts ``[...]``."""
        c = self.config
        if not c.recalibrate:
            return np.ones(matured.shape)
        low, high = c.scale_bounds
        factor = np.minimum(np.maximum((tail[..., 0] + 1e-3) / (tail[..., 1] + 1e-3), low),
                            high)
        return np.where(matured >= c.min_calibration, factor, 1.0)

    def score(self, truth: np.ndarray, mean: np.ndarray, cov: np.ndarray, weight: np.ndarray,
              filter_index: int, k: np.ndarray, cam: np.ndarray,
              budget_group: np.ndarray | None = None) -> None:
        """Score ``D`` matured steps: ``truth [D, 2]`` against the unscaled blends they
        mature (``mean [D, K, 2]``, ``cov [D, K, 2, 2]``, ``weight [D, K]``, the filter's
        component at ``filter_index``), of step ``k`` and camera ``cam`` (``[D]`` each;
        ``budget_group``: what shares one ``hdr_per_call`` budget, default ``cam``: e.g. a
        camera's several calibration units, so that they cost what one does).

        Applied when the state is next read (module docstring), with the results of one
        call at a time. The arrays are kept, not copied: the caller must not change them."""
        self._pending.append(Pending(truth, mean, cov, weight, int(filter_index), k, cam,
                                     cam if budget_group is None else budget_group))
        self._calls += 1
        if len(self._pending) >= MAX_PENDING:
            self.flush()

    def flush(self) -> None:
        """Apply the pending :meth:`score` calls in order (the consecutive ones with the
        same components together) and resolve the marks among them."""
        pending, self._pending, self._calls = self._pending, [], 0
        calls: list[Pending] = []
        marks: list[tuple[int, Mark]] = []  # (the calls before it, the mark)
        for entry in pending:
            if isinstance(entry, Mark):
                marks.append((len(calls), entry))
                continue
            if calls and (entry.weight.shape[1], entry.filter_index) != (
                    calls[0].weight.shape[1], calls[0].filter_index):
                self._apply(calls, marks)
                calls, marks = [], []
            calls.append(entry)
        # (the marks after the last call read the state as it is then: no snapshots)
        last = [mark for position, mark in marks if position == len(calls)]
        self._apply(calls, [(p, m) for p, m in marks if p < len(calls)])
        for mark in last:
            self._marked[mark.handle] = (self._tail_table()[mark.cams],
                                         self._scale_table()[mark.cams])

    def _apply(self, calls: Sequence[Pending], marks: Sequence[tuple[int, Mark]]) -> None:
        """Apply consecutive :meth:`score` calls of one component layout: the experts' and
        the tails' counts call by call (:meth:`_score_experts`), then the region tests in
        rounds (:meth:`_score_blend`, :func:`~uav_predict.self_scoring.pending.tests_in_rounds`),
        and resolve ``marks`` (each after so many of the calls)."""
        if not calls:
            for _, mark in marks:
                self._marked[mark.handle] = (self._tail_table()[mark.cams],
                                             self._scale_table()[mark.cams])
            return
        truth, mean, cov, weight, k, cam, budget = (
            getattr(calls[0], name) if len(calls) == 1
            else np.concatenate([getattr(c, name) for c in calls])
            for name in ('truth', 'mean', 'cov', 'weight', 'k', 'cam', 'budget'))
        fi = calls[0].filter_index
        snapshots = Snapshots(marks, self.horizon)
        tested = self._score_experts(truth, mean, cov, weight, fi, k, cam, budget,
                                     np.cumsum([c.k.size for c in calls]), snapshots)
        at, rate = tested.item, self.config.calibration_rate
        group = cam[at] * self.horizon + k[at]
        weight, mean = weight[at], mean[at]
        is_filter = np.arange(weight.shape[1]) == fi
        # what the tests read that the rounds do not change, for all of them at once: their
        # forecasts' weights and means as they would be made now, and how much the tails can
        # move (their share of the blend's mass, up to the mass the region leaves out: a
        # blend the filter leads moves nothing)
        blend = recalibrated_blend(weight, mean, is_filter,
                                   self._tail_factors(tested.tail, tested.matured),
                                   weighted_mean(weight, mean))
        tail_mass = np.where(blend[2] | is_filter, 0.0, blend[0]).sum(axis=1)
        step = rate * np.minimum(tail_mass / (1.0 - LEVEL), 1.0)
        moves = (step * LEVEL, step * (LEVEL - 1.0))  # outside, inside
        draws = hdr_draws(tested.turn)[tested.call]  # [T, S, 2]
        truth, cov = truth[at], cov[at]
        spread = self._log_tail_spread.reshape(-1)
        if tested.origin.size == 1 and not marks:  # (one call's tests, no marks: one round)
            self._score_blend(np.arange(at.size), group, moves, blend, truth, cov, is_filter,
                              tested, draws)
            return
        for members, reads in tests_in_rounds(group, tested.call, tested.origin, snapshots):
            snapshots.read_spread(reads, spread)
            if members is not None:
                self._score_blend(members, group, moves, blend, truth, cov, is_filter, tested,
                                  draws)
        for handle, (tail, quantile, quantile_filter, matured, spread_at) in snapshots.done():
            self._marked[handle] = (self._tail_factors(tail, matured),
                                    self._scales(quantile, quantile_filter, spread_at,
                                                 matured))

    def _score_experts(self, truth: np.ndarray, mean: np.ndarray, cov: np.ndarray,
                       weight: np.ndarray, fi: int, k: np.ndarray, cam: np.ndarray,
                       budget: np.ndarray, ends: np.ndarray, snapshots: Snapshots) -> Tested:
        """Count the steps of the calls ending at ``ends`` (exclusive) for the experts'
        quantiles and the tails' weight, call by call (their distances in one batch), pick
        each call's steps for the region test (:class:`Tested`) and take the marks'
        snapshots of the state between them."""
        C, N, rate = self._matured.shape[0], self.horizon, self.config.calibration_rate
        self._tails = None  # the tails' counts and the matured counts change below
        weight = weight.copy()  # the model's mixture alone
        weight[:, fi] = 0.0
        weight /= np.maximum(weight.sum(axis=1, keepdims=True), 1e-300)
        d2, outside, core, d2_each = core_distance(truth, mean, cov, weight)
        d2_filter = d2_each[:, fi]
        # how often the truth came from outside the core, against how often the mixture
        # said it would: the light components' weight is scaled by the ratio
        counts = np.stack([outside, np.where(core, 0.0, weight).sum(axis=1)], axis=1)
        group = cam * N + k
        # Robbins-Monro on each step's log quantile of the distance (against its value
        # before the call): up by rate*level when outside, down by rate*(1 - level) inside;
        # its fixed point is the level's quantile. For the model, over the truths that came
        # from its core (the others are the tails' business); for the filter, over all.
        # (Each step's two moves made at once for all the calls.)
        core_rate = rate * (1.0 - outside)
        distance = np.stack([d2, d2_filter])  # [2, D]: the core's, the filter's
        up = np.stack([core_rate * LEVEL, np.full(d2.size, rate * 1.0 * LEVEL)])
        down = np.stack([core_rate * (LEVEL - 1.0),
                         np.full(d2.size, rate * 1.0 * (LEVEL - 1.0))])
        quantiles = self._log_quantiles.reshape(2, -1)
        state = (self._tail.reshape(-1, 2), quantiles[0], quantiles[1],
                 self._matured.reshape(-1))
        tail, matured = state[0], state[3]
        tested = TestsFound()
        start = 0
        for c, end in enumerate(ends.tolist()):
            snapshots.take(c, state)
            part, g = slice(start, end), group[start:end]
            discounted(counts[part], g, C * N, self.decay, tail)
            move = np.where(distance[:, part] > np.exp(quantiles[:, g]), up[:, part],
                            down[:, part])
            distinct = (len(set(g.tolist())) == g.size if g.size <= 64
                        else int(np.bincount(g).max()) <= 1)
            if distinct:  # (in place: add.at's sums)
                quantiles[:, g] += move
                matured[g] += 1
            else:
                np.add.at(quantiles[0], g, move[0])
                np.add.at(quantiles[1], g, move[1])
                np.add.at(matured, g, 1)
            turns, self._hdr_turn = round_robin(budget[part], self.config.hdr_per_call,
                                                self._hdr_turn)
            if turns.size:  # the state its tests read, as it is now
                self._hdr_calls += 1
                tested.add(c, self._hdr_calls, turns + start, g[turns], state)
            start = end
        snapshots.take(len(ends), state)
        return tested.done()

    def _score_blend(self, members: np.ndarray, group: np.ndarray,
                     moves: tuple[np.ndarray, np.ndarray],
                     blend: tuple[np.ndarray, np.ndarray, np.ndarray], truth: np.ndarray,
                     cov: np.ndarray, is_filter: np.ndarray, tested: Tested,
                     draws: np.ndarray) -> None:
        """Robbins-Monro on the tails' factor, from whether the truths lie in the 2σ
        highest-density regions of their forecasts as they would be made now: the tests
        ``members`` (of distinct calibration ``group`` s, camera * N + step, or of one
        call), each moving its group's factor by ``moves`` (outside, inside), with the
        forecasts' recalibrated ``blend`` (weights, means, the model's core), the unscaled
        covariances ``cov`` (``is_filter``: the filter's component), the state each reads
        but for the spread factor (``tested``) and its ``draws [T, S, 2]`` (every array over
        all the tests).

        Where the move rounds away (the tails' share is negligible), the region test cannot
        change the factor, and it is not run."""
        spread = self._log_tail_spread.reshape(-1)
        g = group[members]
        now = spread[g]
        up, down = moves[0][members], moves[1][members]
        ordered = np.sort(g)
        run = (np.arange(g.size) if (ordered[1:] == ordered[:-1]).any()  # (a group's several
               else np.flatnonzero(now + up != now + down))  # steps: all of them tested)
        outside = np.zeros(g.size, dtype=bool)
        if run.size:
            t = members[run]
            scales = self._scales(tested.quantile[t], tested.quantile_filter[t], now[run],
                                  tested.matured[t])
            region_cov = cov[t]
            scaled(region_cov, component_scales(scales, blend[2][t], is_filter), region_cov)
            outside[run] = outside_hdr(truth[t], blend[1][t], region_cov, blend[0][t], LEVEL,
                                       draws[t])
        np.add.at(spread, g, np.where(outside, up, down))
