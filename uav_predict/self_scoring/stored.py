"""The blends self-scoring keeps for its recalibration (:class:`KeptBlends`), made and stored
in batches.

A forecast's blend (its weights and means, the classical experts' merged covariance) depends
on the scoring state only through a few numbers of the moment it was made (the experts'
weights, the classical shares, the point forecast), and only the recalibration and the
answers read it. So :meth:`~uav_predict.self_scoring.online.SelfScoring.combine` queues those
numbers (:class:`Made`) and :meth:`~uav_predict.self_scoring.online.SelfScoring.observe` the
matured steps that read a kept blend (:class:`Matured`), and the blends of every forecast
since the last flush are made together when something reads them (an answer, the
recalibration): the matured steps are handed to the recalibration in their order, each
reading the blend its forecast had, made in this batch or stored before it. The results are
those of one call at a time.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

from uav_predict.predictors.base import Prediction, stack_predictions, weighted_mean
from uav_predict.self_scoring.classical import merged_cov
from uav_predict.self_scoring.kernels import classical_weight, shifted
from uav_predict.self_scoring.recalibration import Recalibration


class Made(NamedTuple):
    """One :meth:`~uav_predict.self_scoring.online.SelfScoring.combine` call's ``B``
    forecasts, for their blends to be made later."""

    at: np.ndarray  # [B] row * N + slot of each one's track and slot
    keep: np.ndarray  # [b] which of them are kept for the calibration (indices into B)
    answer: bool  # whether they are answered (the recalibration is marked for them)
    keys: np.ndarray  # [B] camera * contexts + context
    weights: np.ndarray  # [B, E] the model experts' weights
    own: np.ndarray  # [B, N, K] each model component's weight within its expert
    point: np.ndarray  # [B, N, 2] the point forecast
    model: Prediction  # the model's forecasts
    classical: Prediction  # the filter's, or the bank's J forecasts (to merge with shares)
    shares: np.ndarray | None  # [B, J] the bank's shares (None: the filter's as it is)
    merged_mean: np.ndarray  # [B, N, 2] the classical forecast's mean


class Matured(NamedTuple):
    """One :meth:`~uav_predict.self_scoring.online.SelfScoring.observe` call's ``D`` matured
    steps of kept forecasts, for the recalibration to score."""

    at: np.ndarray  # [D] row * N + slot of the forecast
    k: np.ndarray  # [D] the step
    truth: np.ndarray  # [D, 2] px
    keys: np.ndarray  # [D] the forecast's camera * contexts + context
    budget: np.ndarray  # [D] what shares a region-test budget (the camera)
    filter_index: int  # the filter's component in the blends, as the call saw it


class Blends(NamedTuple):
    """The blends of the forecasts of some :class:`Made` entries, their rows in order."""

    weight: np.ndarray  # [P, N, K + 1]
    mean: np.ndarray  # [P, N, K + 1, 2]
    classical: Prediction  # the classical forecast, one Gaussian per step


class _Kept(NamedTuple):
    """The kept forecasts of a batch: where, when (queue position), and their stored blends."""

    at: np.ndarray  # [P]
    position: np.ndarray  # [P]
    mean: np.ndarray  # [P, N, W, 2], centred on the point forecast
    cov: np.ndarray  # [P, N, W, 2, 2]
    weight: np.ndarray  # [P, N, W]


#: An answer to make: the recalibration's mark, then (keys, weights, means, points, model,
#: classical forecast) to answer from.
Answer = tuple[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, Prediction,
                          Prediction]]


def _joined(parts: Sequence[np.ndarray]) -> np.ndarray:
    """``parts`` joined along the first axis (one part: as it is)."""
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


class KeptBlends:
    """The unscaled blends of the forecasts kept for the recalibration, per track row, slot
    and step, and the calls not applied yet (module docstring).

    Args:
        horizon: Steps ``N`` of every forecast.
    """

    def __init__(self, horizon: int) -> None:
        self.horizon = N = horizon
        self.components = 2  # mixture components stored per forecast step (grows)
        # [R * N (row, slot), step, W, ...] the unscaled blends, weightless components pad them
        self._mean = np.zeros((0, N, self.components, 2))
        self._cov = np.zeros((0, N, self.components, 2, 2))
        self._weight = np.zeros((0, N, self.components))
        self._queue: list[Made | Matured] = []

    @property
    def pending(self) -> int:
        """Calls queued, not applied yet."""
        return len(self._queue)

    def grow(self, rows: int) -> None:
        """Room for ``rows`` track rows (what is stored is kept)."""
        add = rows * self.horizon - self._weight.shape[0]
        N, W = self.horizon, self.components
        self._mean = np.concatenate([self._mean, np.zeros((add, N, W, 2))])
        self._cov = np.concatenate([self._cov, np.broadcast_to(np.eye(2), (add, N, W, 2, 2))])
        self._weight = np.concatenate([self._weight, np.zeros((add, N, W))])

    def widen(self, components: int) -> None:
        """Store ``components`` per step from now on, more than so far (the stored blends
        padded with weightless components; nothing may be queued)."""
        assert not self._queue
        pad = components - self.components
        self._mean = np.concatenate([self._mean, np.zeros((*self._mean.shape[:2], pad, 2))],
                                    axis=2)
        eye = np.broadcast_to(np.eye(2), (*self._cov.shape[:2], pad, 2, 2))
        self._cov = np.concatenate([self._cov, eye], axis=2)
        self._weight = np.concatenate([self._weight, np.zeros((*self._weight.shape[:2], pad))],
                                      axis=2)
        self.components = components

    def add(self, entry: Made | Matured) -> None:
        """Queue a call's forecasts or matured steps."""
        self._queue.append(entry)

    def flush(self, blends: Callable[[Sequence[Made]], Blends],
              calibration: Recalibration) -> list[Answer]:
        """Make the queued forecasts' blends (``blends``: those of the given entries' rows,
        in order), hand the matured steps to ``calibration`` in order, marking it where an
        answered call was, and store the kept blends; returns the answers to make."""
        queue, self._queue = self._queue, []
        positions = [q for q, e in enumerate(queue) if isinstance(e, Made)]
        made = [e for e in queue if isinstance(e, Made)]
        made_blends = blends(made) if made else None
        kept = self._kept(made, positions, made_blends)
        mean, cov, weight = self._read([e for e in queue if isinstance(e, Matured)],
                                       [q for q, e in enumerate(queue)
                                        if isinstance(e, Matured)], kept)
        answers: list[Answer] = []
        step, row = 0, 0  # into the matured steps, into the made rows
        for entry in queue:
            if isinstance(entry, Matured):
                end = step + entry.k.size
                calibration.score(entry.truth, mean[step:end], cov[step:end],
                                  weight[step:end], entry.filter_index, entry.k, entry.keys,
                                  entry.budget)
                step = end
                continue
            rows = slice(row, row + entry.at.size)
            row = rows.stop
            if entry.answer:
                assert made_blends is not None
                answers.append((calibration.mark(entry.keys), (
                    entry.keys, made_blends.weight[rows], made_blends.mean[rows], entry.point,
                    entry.model, made_blends.classical.select(rows))))
        self._store(kept)
        return answers

    def _kept(self, made: Sequence[Made], positions: Sequence[int], blends: Blends | None
              ) -> _Kept:
        """The kept forecasts of ``made`` (at queue ``positions``) and their blends centred on
        the point forecast, padded to :attr:`components` (as stored)."""
        N, W = self.horizon, self.components
        sizes = [e.keep.size for e in made]
        if blends is None or not sum(sizes):
            none = np.zeros(0, dtype=np.int64)
            return _Kept(none, none, np.zeros((0, N, W, 2)), np.zeros((0, N, W, 2, 2)),
                         np.zeros((0, N, W)))
        offsets = np.cumsum([0, *(e.at.size for e in made[:-1])])
        take = _joined([e.keep + o for e, o in zip(made, offsets, strict=True)])
        weight, mean = blends.weight[take], blends.mean[take]
        point = _joined([e.point[e.keep] for e in made])
        model_cov = _joined([e.model.cov_px2[e.keep] for e in made])
        at = _joined([e.at[e.keep] for e in made])
        position = np.repeat(np.asarray(positions, dtype=np.int64), sizes)
        mean = shifted(mean, point - weighted_mean(weight, mean))
        cov = np.concatenate([model_cov, blends.classical.cov_px2[take]], axis=2)
        K = weight.shape[2]
        if K == W:  # (the common case)
            return _Kept(at, position, mean, cov, weight)
        out = _Kept(at, position, np.zeros((take.size, N, W, 2)),
                    np.empty((take.size, N, W, 2, 2)), np.zeros((take.size, N, W)))
        out.mean[:, :, :K], out.cov[:, :, :K], out.weight[:, :, :K] = mean, cov, weight
        out.cov[:, :, K:] = np.eye(2)
        return out

    def _read(self, matured: Sequence[Matured], positions: Sequence[int], kept: _Kept
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(mean, cov, weight)`` that each step of ``matured`` (at queue ``positions``)
        reads: its forecast's blend at its step, the last one kept before it in this batch,
        else the stored one."""
        N, W = self.horizon, self.components
        if not matured:
            return np.zeros((0, W, 2)), np.zeros((0, W, 2, 2)), np.zeros((0, W))
        at = _joined([e.at for e in matured])
        k = _joined([e.k for e in matured])
        flat = at * N + k
        mean = self._mean.reshape(-1, W, 2)[flat]
        cov = self._cov.reshape(-1, W, 2, 2)[flat]
        weight = self._weight.reshape(-1, W)[flat]
        if kept.at.size and int(kept.position.min()) < max(positions):  # (else: all stored)
            span = int(max(kept.position.max(), max(positions))) + 1
            order = np.lexsort((kept.position, kept.at))
            written = kept.at[order] * span + kept.position[order]
            when = np.repeat(np.asarray(positions, dtype=np.int64),
                             [e.k.size for e in matured])
            last = np.searchsorted(written, at * span + when) - 1  # the last write before
            hit = np.flatnonzero((last >= 0) & (kept.at[order][np.maximum(last, 0)] == at))
            if hit.size:
                source = order[last[hit]]
                mean[hit] = kept.mean[source, k[hit]]
                cov[hit] = kept.cov[source, k[hit]]
                weight[hit] = kept.weight[source, k[hit]]
        return mean, cov, weight

    def _store(self, kept: _Kept) -> None:
        """Store the last kept blend of each row and slot of a batch."""
        if not kept.at.size:
            return
        if kept.position[0] == kept.position[-1]:  # one call's: distinct rows and slots
            last: np.ndarray | slice = slice(None)
        else:
            order = np.lexsort((kept.position, kept.at))
            ordered = kept.at[order]
            last = order[np.append(ordered[1:] != ordered[:-1], True)]
        at = kept.at[last]
        self._mean[at] = kept.mean[last]
        self._cov[at] = kept.cov[last]
        self._weight[at] = kept.weight[last]


def blends_of(made: Sequence[Made], component_expert: np.ndarray | None) -> Blends:
    """The blends of the forecasts of ``made``, their rows in order, in one batch (the model's
    components belong to experts ``component_expert``, or None: one expert)."""
    merged = [e.shares is not None for e in made]
    if all(merged) or not any(merged):
        classical = _predictions([e.classical for e in made])
        if merged[0]:
            mean = _joined([e.merged_mean for e in made])
            classical = Prediction.gaussian(mean, merged_cov(
                classical, _joined([e.shares for e in made if e.shares is not None]), mean))
    else:  # (mixed: each call's own)
        classical = _predictions([blends_of([e], component_expert).classical for e in made])
    return blended(_joined([e.weights for e in made]), _joined([e.own for e in made]),
                   _predictions([e.model for e in made]), classical, component_expert)


def blended(weights: np.ndarray, own: np.ndarray, model: Prediction, kalman: Prediction,
            component_expert: np.ndarray | None) -> Blends:
    """The blend of the model's components (``own``: each one's weight within its expert,
    ``component_expert`` its expert) and the classical forecast ``kalman``'s, with the model
    experts' ``weights [B, E]``."""
    share = (weights[:, None, :] if component_expert is None  # [B, 1, 1]
             else weights[:, None, component_expert])  # [B, 1, K]
    weight = np.concatenate(
        [own * share, kalman.weight * classical_weight(weights)[:, None, None]], axis=2)
    mean = np.concatenate([model.mean_px, kalman.mean_px], axis=2)  # [B, N, K+1, 2]
    return Blends(weight, mean, kalman)


def _predictions(parts: Sequence[Prediction]) -> Prediction:
    """The forecasts of ``parts`` as one batch (:func:`stack_predictions`)."""
    return parts[0] if len(parts) == 1 else stack_predictions(parts)
