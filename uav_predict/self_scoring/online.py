"""Online self-scoring: move each forecast towards whichever of model and filter has been right.

The truth of a forecast arrives ``k`` frames after it was made, so a predictor can score
itself causally. :class:`SelfScoring` keeps, per track, the last ``N`` frames' forecasts of
the learned model (or its ``E`` experts) and the Kalman filter, scores every step a new point
matures (a missed frame matures nothing), weighs the model by
``sigmoid(prior - sharpness * (E_camera + E_track))`` and recalibrates the blend
(:mod:`uav_predict.self_scoring.recalibration`). Causal and deterministic given the order of
the points: the node, ``uav-predict evaluate`` and the live evaluator get the same forecasts.
Why each choice, and what was measured: docs/SELF_SCORING.md."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from uav_predict.errors import UavPredictError
from uav_predict.predictors.base import Prediction, Predictor, weighted_mean
from uav_predict.self_scoring.config import SelfScoringConfig
from uav_predict.self_scoring.kernels import (
    component_scales,
    discounted,
    expert_points,
    flat_steps,
    recalibrated_blend,
    round_robin,
    scaled,
    shifted,
)
from uav_predict.self_scoring.recalibration import Recalibration
from uav_predict.self_scoring.report import CameraScore

#: Distinct camera names with a pool of their own; further ones share :data:`OVERFLOW_CAMERA`.
MAX_CAMERAS = 256
OVERFLOW_CAMERA = '\x00 other cameras'


def _filter_weight(weights: np.ndarray) -> np.ndarray:
    """``[B]`` the filter's weight, the rest of the model experts' ``weights [B, E]``: never
    negative (where the model's weight saturates they can sum to 1 + 1 ulp, and a weight of
    -2e-16 has a NaN log)."""
    return np.maximum(1.0 - weights.sum(axis=1), 0.0)


class SelfScoring:
    """Causal expert weighting and recalibration of model and filter forecasts (module doc).

    Tracks and cameras live in arrays (a row per live track, one per camera), so one call
    scores or combines a whole batch of tracks with no per-track Python.

    Args:
        horizon: Steps ``N`` of every forecast.
        config: Settings.
        component_expert: ``[K]`` the expert (``0 .. E - 1``) of each of the model's
            components, as
            :attr:`uav_predict.predictors.rnn_mdn.EnsemblePredictor.component_expert`, or
            None: the model is one expert.
        expert_names: A name per expert, for :meth:`camera_scores` (default ``expert0``,
            ``expert1``, ...).

    Raises:
        UavPredictError: On experts not numbered ``0 .. E - 1``, or a name count that is
            not ``E``.
    """

    def __init__(self, horizon: int, config: SelfScoringConfig | None = None,
                 component_expert: np.ndarray | None = None,
                 expert_names: Sequence[str] | None = None) -> None:
        self.horizon = N = int(horizon)
        self.config = c = config or SelfScoringConfig()
        if component_expert is None:
            self._component_expert: np.ndarray | None = None
            self.experts = 1
        else:
            groups = np.asarray(component_expert, dtype=np.int64)
            E = int(groups.max()) + 1 if groups.size else 0
            if groups.ndim != 1 or E < 1 or np.bincount(groups, minlength=E).min() == 0:
                msg = f'component_expert must number the experts 0 .. E - 1, got {groups}'
                raise UavPredictError(msg)
            self._component_expert = groups
            self.experts = E
        self.expert_names = (tuple(expert_names) if expert_names is not None
                             else tuple(f'expert{e}' for e in range(self.experts)))
        if len(self.expert_names) != self.experts:
            msg = f'{len(self.expert_names)} expert names for {self.experts} experts'
            raise UavPredictError(msg)
        # [K, E] 1 where a component is the expert's: sums over experts are products with it
        self._one_hot = (None if self._component_expert is None
                         else np.eye(self.experts)[self._component_expert])
        # discount per matured step (a forecast has N of them)
        self._camera_decay = 0.5 ** (1.0 / (c.camera_half_life * N))
        self._track_decay = 0.5 ** (1.0 / (c.track_half_life * N))
        self._camera_index: dict[str, int] = {}
        # [C, 1 + E] the model's evidence (its experts' mixture's), then each expert's
        self._cam_evidence = np.zeros((0, 1 + self.experts))
        # the columns of the gathered errors (model, filter, experts) that those are from
        self._evidence_columns = [0, *range(2, 2 + self.experts)] if self.experts > 1 else [0]
        # [C, 2] discounted sum of the model's and filter's mean error (px), and count of
        # matured steps
        self._cam_error = np.zeros((0, 2))
        self._cam_turn = np.zeros(0, dtype=np.int64)  # whose forecasts to keep for calibration
        # [C, 3 + E + 1] discounted sums of the final-step error of each point forecast
        # (model, filter, experts, self-scored), and their count; [C] forecasts scored
        self._forecast_decay = 0.5 ** (1.0 / c.camera_half_life)  # per matured forecast
        self._cam_final = np.zeros((0, 4 + self.experts))
        self._cam_forecasts = np.zeros(0, dtype=np.int64)
        self._calibration = Recalibration(N, c, self._camera_decay)
        self._row_of: dict[int, int] = {}
        self._free: list[int] = []
        self._components = 2  # mixture components stored per forecast step (grows)
        self._filter_index = 1  # the filter's component: after the model's (set by combine)
        self._grow_tracks(16)

    # --- state -------------------------------------------------------------------------------

    def _grow_tracks(self, capacity: int) -> None:
        N = self.horizon
        old = len(getattr(self, '_made_at', ()))

        def grown(array: np.ndarray | None, shape: tuple[int, ...], fill: float | bool
                  ) -> np.ndarray:
            dtype = bool if isinstance(fill, bool) else float if fill != -1 else np.int64
            out = np.full((capacity, *shape), fill, dtype=dtype)
            if array is not None:
                out[:old] = array
            return out

        E = self.experts
        self._made_at = grown(getattr(self, '_made_at', None), (N,), -1)  # [R, N] point index
        # [R, N] whether the forecast's mixtures were kept, to be scored for the calibration
        self._kept = grown(getattr(self, '_kept', None), (N,), False)
        # [R, slot, step, 3 + E, 2] the point forecasts of the model (its experts' mixture),
        # of the filter, of each model expert and the self-scored one: one gather reads them
        self._points = grown(getattr(self, '_points', None), (N, N, 3 + E, 2), 0.0)
        # [R, slot, step, K, ...] the unscaled mixtures (weightless components pad them)
        K = self._components
        self._mean_all = grown(getattr(self, '_mean_all', None), (N, N, K, 2), 0.0)
        self._cov_all = grown(getattr(self, '_cov_all', None), (N, N, K, 2, 2), 1.0)
        self._weight_all = grown(getattr(self, '_weight_all', None), (N, N, K), 0.0)
        self._track_evidence = grown(getattr(self, '_track_evidence', None), (), 0.0)
        self._track_camera = grown(getattr(self, '_track_camera', None), (), -1)
        self._free.extend(range(capacity - 1, old - 1, -1))

    def _store_components(self, rows: np.ndarray, slot: np.ndarray, mean: np.ndarray,
                          covs: Sequence[np.ndarray], weight: np.ndarray) -> None:
        """Keep the unscaled mixtures of new forecasts (padded with weightless components
        to a common count) for the calibration; ``covs``: the covariances of the leading
        components, then of the rest (the model's, the filter's: never concatenated)."""
        K = mean.shape[2]
        if self._components < K:
            pad = K - self._components
            self._mean_all = np.concatenate(
                [self._mean_all, np.zeros((*self._mean_all.shape[:3], pad, 2))], axis=3)
            eye = np.broadcast_to(np.eye(2), (*self._cov_all.shape[:3], pad, 2, 2))
            self._cov_all = np.concatenate([self._cov_all, eye], axis=3)
            self._weight_all = np.concatenate(
                [self._weight_all, np.zeros((*self._weight_all.shape[:3], pad))], axis=3)
            self._components = K
        at = rows * self.horizon + slot  # into [R * N] (row, slot)
        weights = flat_steps(self._weight_all, lead=2)
        if self._components > K:
            weights[at] = 0.0
        flat_steps(self._mean_all, lead=2)[at, :, :K] = mean
        cov_all, start = flat_steps(self._cov_all, lead=2), 0
        for cov in covs:
            cov_all[at, :, start:start + cov.shape[2]] = cov
            start += cov.shape[2]
        weights[at, :, :K] = weight

    def _cameras(self, names: Sequence[str]) -> np.ndarray:
        """``[B]`` camera indices, new cameras added in order of first appearance (beyond
        :data:`MAX_CAMERAS` distinct names, all further ones share one pool: a stream of
        ever-new ``frame_id`` values cannot grow the state without bound)."""
        index = {name: self._camera(name) for name in dict.fromkeys(names)}  # (few: a batch
        return np.array([index[name] for name in names], dtype=np.int64)  # has one or two)

    def _camera(self, name: str) -> int:
        index = self._camera_index.get(name)
        if index is None and len(self._camera_index) >= MAX_CAMERAS:
            name = OVERFLOW_CAMERA
            index = self._camera_index.get(name)
        if index is None:
            index = self._camera_index[name] = len(self._camera_index)
            self._cam_evidence = np.vstack([self._cam_evidence, np.zeros((1, 1 + self.experts))])
            self._cam_error = np.vstack([self._cam_error, np.zeros((1, 2))])
            self._cam_turn = np.append(self._cam_turn, 0)
            self._cam_final = np.vstack([self._cam_final, np.zeros((1, 4 + self.experts))])
            self._cam_forecasts = np.append(self._cam_forecasts, 0)
            self._calibration.add_camera()
        return index

    def _rows(self, track_ids: Sequence[int], cameras: np.ndarray) -> np.ndarray:
        """``[B]`` rows of the tracks, new tracks given a fresh row (with no evidence)."""
        rows = [self._row_of.get(t) for t in track_ids]
        for b, row in enumerate(rows):
            if row is None:
                if not self._free:
                    self._grow_tracks(2 * len(self._made_at))
                row = rows[b] = self._row_of[track_ids[b]] = self._free.pop()
                self._track_camera[row] = cameras[b]
        return np.array(rows, dtype=np.int64)

    def end_track(self, track_id: int) -> None:
        """Forget a track's pending forecasts (its camera keeps what was learned)."""
        row = self._row_of.pop(track_id, None)
        if row is not None:
            self._made_at[row] = -1
            self._kept[row] = False
            self._track_evidence[row] = 0.0
            self._track_camera[row] = -1
            self._free.append(row)

    def model_weights(self, track_ids: Sequence[int], cameras: Sequence[str]) -> np.ndarray:
        """``[B]`` the model's weight (all its experts') for the next forecast of each track."""
        return self.expert_weights(track_ids, cameras).sum(axis=1)

    def expert_weights(self, track_ids: Sequence[int], cameras: Sequence[str]) -> np.ndarray:
        """``[B, E]`` each model expert's weight for the next forecast of each track (the
        filter has the rest)."""
        cams = self._cameras(cameras)
        rows = np.array([self._row_of.get(t, -1) for t in track_ids], dtype=np.int64)
        return self._weights(cams, rows)

    def _weights(self, cams: np.ndarray, rows: np.ndarray, sharpness: float | None = None
                 ) -> np.ndarray:
        """``[B, E]`` the model experts' weights (the filter has the rest).

        A label style belongs to a camera, so the experts are weighed against each other by
        the camera's evidence alone: ``pi = softmax(-sharpness * E_camera)``; the model, their
        ``pi``-mixture, is weighed against the filter as one expert is, by the camera's and the
        track's evidence of the mixture's own point forecasts:
        ``pi * sigmoid(prior - sharpness * (E_camera + E_track))``, at ``config.sharpness``
        unless ``sharpness`` is given."""
        c = self.config
        sharpness = c.sharpness if sharpness is None else sharpness
        evidence = self._cam_evidence[cams, 0] + np.where(rows >= 0, self._track_evidence[rows],
                                                       0.0)
        z = np.clip(c.prior - sharpness * evidence, -50.0, 50.0)  # [B]
        return self._shares(cams, sharpness) / (1.0 + np.exp(-z))[:, None]

    def _shares(self, cams: np.ndarray, sharpness: float | None = None) -> np.ndarray:
        """``[B, E]`` the experts' shares of the model: ``softmax(-sharpness *
        E_camera)`` over each one's camera evidence against the filter."""
        if self.experts == 1:
            return np.ones((cams.size, 1))
        sharpness = self.config.sharpness if sharpness is None else sharpness
        logits = -sharpness * self._cam_evidence[:, 1:]  # per camera, then gathered
        share = np.exp(logits - logits.max(axis=1, keepdims=True))
        return (share / share.sum(axis=1, keepdims=True))[cams]

    def scales(self, cameras: Sequence[str]) -> np.ndarray:
        """``[B, N, 3]`` covariance scale per step of the model's core components, of the
        filter's and of the model's other components (:meth:`Recalibration.scales`)."""
        return self._calibration.scales(self._cameras(cameras))

    def tail_factors(self, cameras: Sequence[str]) -> np.ndarray:
        """``[B, N]`` factor on the weight of the model's components outside its core
        (:meth:`Recalibration.tail_factors`)."""
        return self._calibration.tail_factors(self._cameras(cameras))

    # --- scoring -----------------------------------------------------------------------------

    def observe(self, track_ids: Sequence[int], cameras: Sequence[str],
                indices: Sequence[int], uv_px: np.ndarray) -> None:
        """Score the pending forecasts that the tracks' new points mature.

        Call it with each track's every point, in order, and before :meth:`combine` of the
        forecast made at that point; a call takes distinct tracks (one point each).

        Args:
            track_ids: ``B`` distinct track identifiers.
            cameras: Their camera names.
            indices: ``B`` index of the new point's frame within its track.
            uv_px: ``[B, 2]`` the new points, px; NaN for a missed frame (it matures nothing).
        """
        seen = np.isfinite(np.asarray(uv_px, dtype=float).reshape(-1, 2)).all(axis=1)
        known = [b for b, t in enumerate(track_ids) if seen[b] and t in self._row_of]
        if not known:
            return
        rows = np.array([self._row_of[track_ids[b]] for b in known])
        points = np.asarray(uv_px, dtype=float).reshape(-1, 2)[known]  # [R, 2]
        steps = np.asarray(indices, dtype=np.int64)[known][:, None] - self._made_at[rows]
        due = (self._made_at[rows] >= 0) & (steps >= 1) & (steps <= self.horizon)
        r, slot = np.nonzero(due)  # items in track order, then slot order
        if r.size == 0:
            return
        k = steps[r, slot] - 1
        row = rows[r]
        truth = points[r]  # [D, 2]
        at = (row * self.horizon + slot) * self.horizon + k  # into [R * N * N] (row, slot, k)
        points_at = flat_steps(self._points)[at]  # [D, 3 + E, 2]
        errors = np.hypot(points_at[..., 0] - truth[:, 0, None],
                          points_at[..., 1] - truth[:, 1, None])  # [D, 3 + E]
        e_model, e_filter = errors[:, 0], errors[:, 1]
        cam = self._track_camera[row]
        C = len(self._camera_index)
        c = self.config
        # the camera's error level, this call's steps included, makes the terms scale free
        discounted(np.stack([0.5 * (e_model + e_filter), np.ones(r.size)], axis=1), cam, C,
                   self._camera_decay, self._cam_error)
        level = self._cam_error[cam, 0] / self._cam_error[cam, 1] + c.eps_px
        # the model's terms, then each expert's (if there are several), against the filter's
        scored = self._evidence_columns
        terms = errors[:, scored] - e_filter[:, None]
        terms /= (level * self.horizon)[:, None]
        discounted(terms, cam, C, self._camera_decay, self._cam_evidence[:, :len(scored)])
        evidence = self._track_evidence[rows]
        discounted(terms[:, 0], r, len(rows), self._track_decay, evidence, ordered=True)
        self._track_evidence[rows] = evidence
        self._score_final_steps(errors, k, cam, C)
        if c.recalibrate:
            kept = np.flatnonzero(self._kept[row, slot])
            if kept.size:
                at, k, cam = at[kept], k[kept], cam[kept]
                self._calibration.score(
                    truth[kept], flat_steps(self._mean_all)[at], flat_steps(self._cov_all)[at],
                    flat_steps(self._weight_all)[at], self._filter_index, k, cam)

    def _score_final_steps(self, errors: np.ndarray, k: np.ndarray, cam: np.ndarray,
                           cameras: int) -> None:
        """Add the matured forecasts' final-step errors (``errors [D, 3 + E]`` where ``k``
        is the last step) to their cameras' discounted sums (:meth:`camera_scores`)."""
        final = np.flatnonzero(k == self.horizon - 1)
        if final.size:
            values = np.concatenate([errors[final], np.ones((final.size, 1))], axis=1)
            discounted(values, cam[final], cameras, self._forecast_decay, self._cam_final)
            self._cam_forecasts += np.bincount(cam[final], minlength=cameras)

    def camera_scores(self) -> list[CameraScore]:
        """How each camera's forecasts have done, as the scoring measured them (causal: each
        forecast scored when its last step's truth arrived), cameras in order of first
        appearance, the experts under :attr:`expert_names`."""
        E = self.experts
        names = self.expert_names
        cams = np.arange(len(self._camera_index))
        weights = self._weights(cams, np.full(cams.size, -1))  # [C, E] with no track evidence
        count = self._cam_final[:, -1:]
        fde = np.divide(self._cam_final[:, :-1], count, out=np.full((cams.size, 3 + E), np.nan),
                        where=count > 0)  # [C, 3 + E] model, filter, experts, self-scored
        return [CameraScore(
            name, int(self._cam_forecasts[c]),
            {'self_scored': float(fde[c, -1]), 'model': float(fde[c, 0]),
             'filter': float(fde[c, 1])},
            dict(zip(names, map(float, fde[c, 2:-1]), strict=True)),
            float(weights[c].sum()), dict(zip(names, map(float, weights[c]), strict=True)),
            self.config.camera_half_life)
            for name, c in self._camera_index.items()]

    def combine(self, track_ids: Sequence[int], cameras: Sequence[str],
                indices: Sequence[int], model: Prediction, kalman: Prediction) -> Prediction:
        """The weighted, recalibrated forecasts of ``B`` distinct tracks made at their points
        ``indices``, recorded to be scored when their truth arrives.

        Args:
            track_ids: ``B`` distinct track identifiers.
            cameras: ``B`` camera names (``frame_id``).
            indices: ``B`` index of each track's latest point (the forecast's origin).
            model: ``B`` model forecasts, ``K`` components.
            kalman: ``B`` filter forecasts (one component).

        Returns:
            ``B`` forecasts with ``K + 1`` components (the model's, then the filter's).
        """
        if self._component_expert is not None and (
                self._component_expert.size != model.components):
            msg = (f'the model forecast has {model.components} components, the experts '
                   f'cover {self._component_expert.size}')
            raise UavPredictError(msg)
        cams = self._cameras(cameras)
        rows = self._rows(track_ids, cams)
        weight, mean, points, filter_point, point = self._mixture(cams, rows, model, kalman)
        slot = np.asarray(indices, dtype=np.int64) % self.horizon
        self._made_at[rows, slot] = indices
        self._points[rows, slot] = np.concatenate(
            [weighted_mean(self._shares(cams)[:, None], points)[:, :, None],
             filter_point[:, :, None], points, point[:, :, None]], axis=2)
        self._filter_index = model.components
        if self.config.recalibrate:
            self._keep_for_calibration(cams, rows, slot, weight, mean, point, model, kalman)
        return self._recalibrated(cams, weight, mean, point, model, kalman)

    def _mixture(self, cams: np.ndarray, rows: np.ndarray, model: Prediction,
                 kalman: Prediction) -> tuple[np.ndarray, ...]:
        """The weighted mixture of the experts and the filter: its weights ``[B, N, K+1]``
        and means ``[B, N, K+1, 2]``, each model expert's point ``[B, N, E, 2]``, the filter's
        ``[B, N, 2]`` and the point forecast ``[B, N, 2]`` it is centred on."""
        c = self.config
        weights = self._weights(cams, rows)  # [B, E]
        # each expert's components, renormalised within the expert, times its weight
        own, points = expert_points(model.weight, model.mean_px,
                                    self._one_hot)  # [B, N, K], [B, N, E, 2]
        share = (weights[:, None, :] if self._component_expert is None  # [B, 1, 1]
                 else weights[:, None, self._component_expert])  # [B, 1, K]
        weight = np.concatenate(
            [own * share, kalman.weight * _filter_weight(weights)[:, None, None]], axis=2)
        mean = np.concatenate([model.mean_px, kalman.mean_px], axis=2)  # [B, N, K+1, 2]
        filter_point = kalman.point_px()  # [B, N, 2]
        if c.point_sharpness != c.sharpness:  # the point blended more gently: centre on it
            gentle = self._weights(cams, rows, c.point_sharpness)  # [B, E]
            point = (weighted_mean(gentle[:, None], points)
                     + _filter_weight(gentle)[:, None, None] * filter_point)
        else:
            point = weighted_mean(weight, mean)  # the mixture's mean
        return weight, mean, points, filter_point, point

    def _keep_for_calibration(self, cams: np.ndarray, rows: np.ndarray, slot: np.ndarray,
                              weight: np.ndarray, mean: np.ndarray, point: np.ndarray,
                              model: Prediction, kalman: Prediction) -> None:
        """Store the mixtures of at most ``calibration_per_call`` tracks per camera, in turn,
        centred on their point forecasts, for the recalibration."""
        keep, self._cam_turn = round_robin(cams, self.config.calibration_per_call, self._cam_turn)
        self._kept[rows, slot] = False
        self._kept[rows[keep], slot[keep]] = True
        take = slice(None) if keep.size == rows.size else keep  # (all: views, no copies)
        kept_weight, kept_mean = weight[take], mean[take]
        self._store_components(  # centred on the point forecast
            rows[take], slot[take],
            shifted(kept_mean, point[take] - weighted_mean(kept_weight, kept_mean)),
            (model.cov_px2[take], kalman.cov_px2[take]), kept_weight)

    def _recalibrated(self, cams: np.ndarray, weight: np.ndarray, mean: np.ndarray,
                      point: np.ndarray, model: Prediction, kalman: Prediction) -> Prediction:
        """The mixture with each camera's tail factors and spread scales applied."""
        K = model.components
        is_filter = np.arange(K + 1) == K
        weight, mean, core = recalibrated_blend(weight, mean, is_filter,
                                                self._calibration.tail_factors(cams), point)
        factor = component_scales(self._calibration.scales(cams), core, is_filter)
        cov = np.empty((*mean.shape[:3], 2, 2))  # [B, N, K + 1, 2, 2], rescaled
        scaled(model.cov_px2, factor[..., :K], cov[:, :, :K])
        scaled(kalman.cov_px2, factor[..., K:], cov[:, :, K:])
        return Prediction(mean, cov, weight)

    def score_rounds(self, rounds: Sequence[np.ndarray], track_ids: Sequence[int],
                     cameras: Sequence[str], indices: np.ndarray, uv_px: np.ndarray,
                     ready: np.ndarray, model: Prediction, kalman: Prediction | None
                     ) -> list[tuple[np.ndarray, Prediction]]:
        """:meth:`observe` the ``P`` points of one tracker step and :meth:`combine` the
        forecasts made at the ``ready`` ones.

        The points are scored in rounds (the first point of every track, then the second,
        ...), each round's forecasts combined after its points are scored, so a track with
        several points in one step is handled as if they came one by one.

        Args:
            rounds: Per round, the indices (into the ``P``) of its points.
            track_ids: ``P`` each point's track.
            cameras: ``P`` each point's camera name.
            indices: ``[P]`` each point's index within its track.
            uv_px: ``[P, 2]`` the points, px.
            ready: ``[B]`` the points the model forecast from (indices into the ``P``).
            model: ``B`` model forecasts, in the order of ``ready``.
            kalman: ``B`` filter forecasts of the same windows, or None if there are none.

        Returns:
            ``(points, forecasts)`` pairs: combined forecasts where the filter's is finite,
            the model's as they are where it is not (or there is none).
        """
        usable = (np.zeros(ready.size, dtype=bool) if kalman is None
                  else kalman.finite_rows())  # tracks with a finite filter forecast
        filtered = kalman if kalman is not None else model  # (only read where usable)
        slot = np.full(len(track_ids), -1, dtype=np.int64)
        slot[ready] = np.arange(ready.size)
        out = []
        for members in rounds:
            self._observe_round(members, track_ids, cameras, indices, uv_px)
            s = slot[members]
            has = s >= 0
            both = members[has][usable[s[has]]]
            if both.size:
                rows = slot[both]
                whole = rows.size == ready.size and bool((rows == np.arange(rows.size)).all())
                out.append((both, self.combine(
                    [track_ids[i] for i in both.tolist()], [cameras[i] for i in both.tolist()],
                    indices[both], model if whole else model.select(rows),
                    filtered if whole else filtered.select(rows))))
            raw = members[has][~usable[s[has]]]
            if raw.size:
                out.append((raw, model.select(slot[raw])))
        return out


    def observe_rounds(self, rounds: Sequence[np.ndarray], track_ids: Sequence[int],
                       cameras: Sequence[str], indices: np.ndarray, uv_px: np.ndarray) -> None:
        """:meth:`observe` a tracker step's points (arguments as :meth:`score_rounds`)."""
        for members in rounds:
            self._observe_round(members, track_ids, cameras, indices, uv_px)

    def _observe_round(self, members: np.ndarray, track_ids: Sequence[int],
                       cameras: Sequence[str], indices: np.ndarray, uv_px: np.ndarray) -> None:
        picked = members.tolist()
        self.observe([track_ids[i] for i in picked], [cameras[i] for i in picked],
                     indices[members], uv_px[members])


def new_scoring(model: Predictor, config: SelfScoringConfig | None = None) -> SelfScoring:
    """A fresh :class:`SelfScoring` for ``model`` (with its experts and their names)."""
    return SelfScoring(model.horizon, config, getattr(model, 'component_expert', None),
                       getattr(model, 'expert_names', None))
