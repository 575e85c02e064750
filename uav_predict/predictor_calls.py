"""The tracker's calls of its model and fallback, guarded so that no forecast is non-finite.

:class:`PredictorCalls` makes every ``predict`` call of :class:`uav_predict.tracker.Tracker`
and counts it in the tracker's :class:`~uav_predict.track_types.TrackerStats`. A model that
raises or returns a wrong-sized or non-finite batch fails the whole batch (the tracker then
uses the fallback for it; logged sparsely, as a broken model fails every frame). A fallback
batch that raises is retried one window at a time, so one bad window cannot cost the others
their prediction; a window still without a finite forecast is dropped and counted. This module
imports no ROS.
"""

from __future__ import annotations

import logging

import numpy as np

from uav_predict.predictors.base import ImageFrames, Prediction, Predictor
from uav_predict.track_types import TrackerStats

# The tracker's log: these calls are part of its step, and its readers filter by its name.
LOG = logging.getLogger('uav_predict.tracker')


class PredictorCalls:
    """Guarded ``predict`` calls of ``model`` and ``fallback``, counted in ``stats``.

    Args:
        model: The main predictor, or None (then only the fallback is called).
        fallback: The predictor of short tracks and of failed model batches.
        stats: The tracker's counters (calls, batch sizes, failures, drops).
    """

    def __init__(self, model: Predictor | None, fallback: Predictor,
                 stats: TrackerStats) -> None:
        self.model = model
        self.fallback = fallback
        self.stats = stats

    def model_batch(self, batch: np.ndarray, frames: ImageFrames | None = None,
                    last_forecast: Prediction | None = None,
                    known: np.ndarray | None = None) -> Prediction | None:
        """The model's forecasts of the ``[B, T, 2]`` windows, or None if it failed
        (``last_forecast``, ``known``: passed on to a model that ``takes_last_forecast``)."""
        assert self.model is not None
        try:
            if last_forecast is not None and getattr(self.model, 'takes_last_forecast', False):
                result = self.model.predict(batch, frames,  # type: ignore[call-arg]
                                            last_forecast=last_forecast, known=known)
            else:
                result = (self.model.predict(batch) if frames is None
                          else self.model.predict(batch, frames))
        except Exception as exc:  # any model bug must degrade to the fallback, not crash
            self._model_failed(f'{type(exc).__name__}: {exc}')
            return None
        finite = result.is_finite()
        if result.batch != batch.shape[0] or not finite:
            self._model_failed(f'returned {result.batch} predictions for {batch.shape[0]} '
                               f'tracks, finite={finite}')
            return None
        self.stats.calls[self.model.name] += 1
        self.stats.model_batch_sizes[batch.shape[0]] += 1
        return result

    def _model_failed(self, reason: str) -> None:
        self.stats.model_failures += 1
        count = self.stats.model_failures
        if count <= 3 or count % 1000 == 0:  # a broken model fails every frame: keep logs short
            LOG.warning('model %s failed (%d times so far), using %s for this batch: %s',
                        self.model.name if self.model else '?', count, self.fallback.name,
                        reason)

    def second_opinion(self, batch: np.ndarray) -> Prediction | None:
        """The fallback's forecasts of the ``[B, T, 2]`` windows in one call, or None if it
        raised (the model's forecasts are then used as they are)."""
        try:
            result = self.fallback.predict(batch)
        except Exception as exc:  # the model's forecasts stand without a second opinion
            LOG.debug('fallback %s failed for self-scoring: %s', self.fallback.name, exc)
            return None
        self.stats.calls[self.fallback.name] += 1
        return result if result.batch == batch.shape[0] else None

    def fallback_batch(self, batch: np.ndarray) -> tuple[Prediction | None, np.ndarray]:
        """``[B]`` which of the ``[B, L, 2]`` windows got a usable fallback prediction (not
        for a track whose prediction is not finite, or for which the fallback raised), and
        those predictions (None when there are none)."""
        B = batch.shape[0]
        try:
            result = self.fallback.predict(batch)
            self.stats.calls[self.fallback.name] += 1
            if result.batch != B:
                msg = f'returned {result.batch} predictions for {B} tracks'
                raise ValueError(msg)
        except Exception as exc:  # one bad window must not cost the others their prediction
            if B > 1:
                return self._fallback_singly(batch)
            self._drop(f'{type(exc).__name__}: {exc}')
            return None, np.zeros(1, dtype=bool)
        keep = result.finite_rows()
        if keep.all():
            return result, keep
        for b in np.flatnonzero(~keep).tolist():
            self._drop(f'non-finite forecast from {batch[b, -1].tolist()} px')
        return (result.select(keep) if keep.any() else None), keep

    def _fallback_singly(self, batch: np.ndarray) -> tuple[Prediction | None, np.ndarray]:
        """:meth:`fallback_batch` one window at a time."""
        singles = [self.fallback_batch(batch[b:b + 1]) for b in range(batch.shape[0])]
        keep = np.array([bool(k[0]) for _, k in singles])
        made = [p for p, k in singles if k[0] and p is not None]
        if not made:
            return None, keep
        return Prediction(np.concatenate([p.mean_px for p in made]),
                          np.concatenate([p.cov_px2 for p in made]),
                          np.concatenate([p.weight for p in made])), keep

    def _drop(self, reason: str) -> None:
        self.stats.dropped_predictions += 1
        count = self.stats.dropped_predictions
        if count <= 3 or count % 1000 == 0:
            LOG.warning('fallback %s made no usable prediction (%d dropped so far): %s',
                        self.fallback.name, count, reason)
