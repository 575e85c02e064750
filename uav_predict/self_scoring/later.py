"""Self-scoring's answers made after the fact (:class:`LaterMixin`, part of
:class:`~uav_predict.self_scoring.online.SelfScoring`): a replay records every forecast and
asks for the answers it wants afterwards, so that the recalibration, which only the answers
read, is applied in large batches (:mod:`~uav_predict.self_scoring.recalibration`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from uav_predict.predictors.base import Prediction, stack_predictions
from uav_predict.self_scoring.recalibration import Recalibration
from uav_predict.self_scoring.stored import Answer


class LaterMixin:
    """:meth:`record`, :meth:`combine_later` and :meth:`answers` over the recording and the
    answer of :meth:`~uav_predict.self_scoring.online.SelfScoring.combine`."""

    _calibration: Recalibration
    _ready: list[Answer]

    def _record(self, track_ids: Sequence[int], cameras: Sequence[str],
                indices: Sequence[int], model: Prediction, kalman: Prediction,
                context: np.ndarray | None, answer: bool,
                points: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        raise NotImplementedError

    def _flush(self) -> None:
        raise NotImplementedError

    def _recalibrated(self, keys: np.ndarray, weight: np.ndarray, mean: np.ndarray,
                      point: np.ndarray, model: Prediction, kalman: Prediction,
                      tables: tuple[np.ndarray, np.ndarray] | None = None) -> Prediction:
        raise NotImplementedError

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
