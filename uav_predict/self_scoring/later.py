"""Self-scoring's forecasts recorded and answered (:class:`LaterMixin`, part of
:class:`~uav_predict.self_scoring.online.SelfScoring`): at once (:meth:`LaterMixin.combine`,
the node), or after the fact: a replay records every forecast and asks for the answers it
wants afterwards, so that the blends and the recalibration, which only the answers read, are
made and applied in large batches (:mod:`~uav_predict.self_scoring.stored`,
:mod:`~uav_predict.self_scoring.recalibration`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from uav_predict.predictors.base import Prediction, stack_predictions
from uav_predict.self_scoring.recalibration import Recalibration
from uav_predict.self_scoring.stored import Answer, Blends, KeptBlends, Made, Matured

#: Most calls queued before their blends are made (:class:`KeptBlends`; a bound on memory).
MAX_QUEUED = 512


class LaterMixin:
    """:meth:`combine`, :meth:`record`, :meth:`combine_later` and :meth:`answers` over the
    recording and the answer of
    :class:`~uav_predict.self_scoring.online.SelfScoring`."""

    _calibration: Recalibration
    _kept_blends: KeptBlends
    _ready: list[Answer]

    def _blends(self, made: Sequence[Made]) -> Blends:
        raise NotImplementedError

    def _record(self, track_ids: Sequence[int], cameras: Sequence[str],
                indices: Sequence[int], model: Prediction, kalman: Prediction,
                context: np.ndarray | None, answer: bool,
                points: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        raise NotImplementedError

    def _recalibrated(self, keys: np.ndarray, weight: np.ndarray, mean: np.ndarray,
                      point: np.ndarray, model: Prediction, kalman: Prediction,
                      tables: tuple[np.ndarray, np.ndarray] | None = None) -> Prediction:
        raise NotImplementedError

    def combine(self, track_ids: Sequence[int], cameras: Sequence[str],
                indices: Sequence[int], model: Prediction, kalman: Prediction,
                context: np.ndarray | None = None) -> Prediction:
        """The weighted, recalibrated forecasts of ``B`` distinct tracks made at their points
        ``indices``, recorded to be scored when their truth arrives.

        Args:
            track_ids: ``B`` distinct track identifiers.
            cameras: ``B`` camera names (``frame_id``).
            indices: ``B`` index of each track's latest point (the forecast's origin).
            model: ``B`` model forecasts, ``K`` components.
            kalman: ``B`` classical forecasts: the filter's (one component), or the classical
                experts' (:meth:`ClassicalPool.forecasts`, one component each, merged here
                with their shares in each window's context).
            context: ``[B]`` the windows' contexts (default 0).

        Returns:
            ``B`` forecasts with ``K + 1`` components (the model's, then the classical one).
        """
        self._record(track_ids, cameras, indices, model, kalman, context, answer=True)
        self._flush()
        handle, made = self._ready.pop()
        return self._recalibrated(*made, self._calibration.marked(handle))

    def _queue(self, entry: Made | Matured) -> None:
        """Queue a call's forecasts or matured steps for :meth:`_flush` (it runs at a bound
        on how many wait)."""
        self._kept_blends.add(entry)
        if self._kept_blends.pending >= MAX_QUEUED:
            self._flush()

    def _flush(self) -> None:
        """Make the queued forecasts' blends, hand the matured steps to the recalibration
        (:meth:`KeptBlends.flush`) and keep the answers to make."""
        self._ready.extend(self._kept_blends.flush(self._blends, self._calibration))

    def record(self, track_ids: Sequence[int], cameras: Sequence[str],
               indices: Sequence[int], model: Prediction, kalman: Prediction,
               context: np.ndarray | None = None,
               points: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """Record the forecasts as :meth:`combine` does, without answering them (a replay
        that wants no answer there: their blends are made, and the recalibration applied,
        with later calls'). Arguments as :meth:`combine`; ``points``: the model's
        :meth:`expert_points`, if made already (a replay makes those of many forecasts
        together)."""
        self._record(track_ids, cameras, indices, model, kalman, context, False, points)

    def combine_later(self, track_ids: Sequence[int], cameras: Sequence[str],
                      indices: Sequence[int], model: Prediction, kalman: Prediction,
                      context: np.ndarray | None = None,
                      points: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """:meth:`combine`, its answer given by the next :meth:`answers` (a replay that
        answers afterwards: the blends are then made, and the recalibration applied, in
        large batches, the answer with the state it had here). Arguments as
        :meth:`record`."""
        self._record(track_ids, cameras, indices, model, kalman, context, True, points)

    def answers(self) -> list[Prediction]:
        """The answers of the :meth:`combine_later` calls since the last :meth:`answers`, in
        order: what :meth:`combine` would have returned (made together)."""
        self._flush()
        ready, self._ready = self._ready, []
        if not ready:
            return []
        tables = [self._calibration.marked(handle) for handle, _ in ready]
        parts = list(zip(*(made for _, made in ready), strict=True))
        keys, weight, mean, point = (np.concatenate(part) for part in parts[:4])
        joined = self._recalibrated(keys, weight, mean, point, stack_predictions(parts[4]),
                                    stack_predictions(parts[5]),
                                    (np.concatenate([t[0] for t in tables]),
                                     np.concatenate([t[1] for t in tables])))
        ends = np.cumsum([made[0].size for _, made in ready])
        return [joined.select(slice(int(a), int(b)))
                for a, b in zip([0, *ends[:-1]], ends, strict=True)]
