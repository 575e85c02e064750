"""Online self-scoring: move each forecast towards whichever of model and filter has been right.

The truth of a forecast arrives ``k`` frames after it was made, so a predictor can score
itself causally. :class:`SelfScoring` keeps, per track, the last ``N`` frames' forecasts of
the learned model (or its ``E`` experts) and the Kalman filter, scores every step a new point
matures (a missed frame matures nothing), weighs the model by
``sigmoid(prior - sharpness * (E_camera + E_track))`` and recalibrates the blend
(:mod:`uav_predict.self_scoring.recalibration`). What only the answers and the recalibration
read (the forecasts' blends, the recalibration's updates) is made in batches when read
(:mod:`uav_predict.self_scoring.stored`), with the results of one call at a time. Causal and
deterministic given the order of the points: the node, ``uav-predict evaluate`` and the live
evaluator get the same forecasts. Why each choice, and what was measured:
docs/SELF_SCORING.md."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from uav_predict.errors import UavPredictError
from uav_predict.predictors.base import Prediction, Predictor, weighted_mean
from uav_predict.self_scoring.classical import ClassicalPool, merged_cov
from uav_predict.self_scoring.config import SelfScoringConfig
from uav_predict.self_scoring.kernels import (
    classical_weight,
    component_scales,
    discounted,
    discounted_together,
    expert_groups,
    expert_points,
    flat_steps,
    recalibrated_blend,
    round_robin,
    scaled,
)
from uav_predict.self_scoring.later import LaterMixin
from uav_predict.self_scoring.recalibration import Recalibration
from uav_predict.self_scoring.report import CameraScore, camera_scores
from uav_predict.self_scoring.rounds import RoundsMixin
from uav_predict.self_scoring.stored import (
    Answer,
    Blends,
    KeptBlends,
    Made,
    Matured,
    blended,
    blends_of,
)

#: Distinct camera names with a pool of their own; further ones share :data:`OVERFLOW_CAMERA`.
MAX_CAMERAS = 256
OVERFLOW_CAMERA = '\x00 other cameras'


class SelfScoring(LaterMixin, RoundsMixin):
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
        self._component_expert, self.expert_names = expert_groups(component_expert,
                                                                  expert_names)
        self.experts = len(self.expert_names)
        # [K, E] 1 where a component is the expert's: sums over experts are products with it
        self._one_hot = (None if self._component_expert is None
                         else np.eye(self.experts)[self._component_expert])
        # discount per matured step (a forecast has N of them)
        self._camera_decay = 0.5 ** (1.0 / (c.camera_half_life * N))
        self._track_decay = 0.5 ** (1.0 / (c.track_half_life * N))
        self._camera_index: dict[str, int] = {}
        self.classical = ClassicalPool(N, c)
        self._contexts = self.classical.contexts
        # point columns of the classical bank's experts (none for the filter alone)
        self._bank = self.classical.experts if self.classical.experts > 1 else 0
        # [C * X, 2] the model's evidence (its experts' mixture's) against the classical
        # forecast per camera and context, and the discounted count of its matured steps
        self._ctx_evidence = np.zeros((0, 2))
        # [C, E] each model expert's evidence (if there are several)
        self._cam_evidence = np.zeros((0, self.experts if self.experts > 1 else 0))
        # the columns of the gathered errors (model, classical, experts) those are from
        self._evidence_columns = [0, *range(2, 2 + self.experts)] if self.experts > 1 else [0]
        # [C, 2] discounted sum of the model's and filter's mean error (px), and count of
        # matured steps
        self._cam_error = np.zeros((0, 2))
        self._cam_turn = np.zeros(0, dtype=np.int64)  # whose forecasts to keep for calibration
        # [C, 3 + E + J + 1] discounted sums of the final-step error of each point forecast
        # (model, classical, experts, self-scored, bank), and their count; [C] forecasts
        self._forecast_decay = 0.5 ** (1.0 / c.camera_half_life)  # per matured forecast
        self._cam_final = np.zeros((0, 4 + self.experts + self._bank))
        self._cam_forecasts = np.zeros(0, dtype=np.int64)
        self._calibration = Recalibration(N, c, self._camera_decay)
        self._row_of: dict[int, int] = {}
        self._free: list[int] = []
        self._kept_blends = KeptBlends(N)  # the blends kept for the recalibration
        self._ready: list[Answer] = []  # answers the blends are made for, to be made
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
        # [R, slot, step, 3 + E + J, 2] the point forecasts of the model (its experts'
        # mixture), the classical one, each model expert's, the self-scored one and each
        # classical expert's (with a bank): one gather reads them
        self._points = grown(getattr(self, '_points', None), (N, N, 3 + E + self._bank, 2),
                             0.0)
        # [R, slot] camera * contexts + context of the forecast
        self._context = grown(getattr(self, '_context', None), (N,), -1)
        self._kept_blends.grow(capacity)
        self._track_evidence = grown(getattr(self, '_track_evidence', None), (), 0.0)
        self._track_camera = grown(getattr(self, '_track_camera', None), (), -1)
        self._free.extend(range(capacity - 1, old - 1, -1))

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
            self._cam_evidence = np.vstack([self._cam_evidence,
                                            np.zeros((1, self._cam_evidence.shape[1]))])
            self._ctx_evidence = np.vstack([self._ctx_evidence, np.zeros((self._contexts, 2))])
            self._cam_error = np.vstack([self._cam_error, np.zeros((1, 2))])
            self._cam_turn = np.append(self._cam_turn, 0)
            self._cam_final = np.vstack([self._cam_final,
                                         np.zeros((1, self._cam_final.shape[1]))])
            self._cam_forecasts = np.append(self._cam_forecasts, 0)
            for _ in range(self._contexts):  # calibrated per camera and context
                self._calibration.add_camera()
            self.classical.add_camera()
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

    def expert_weights(self, track_ids: Sequence[int], cameras: Sequence[str],
                       context: np.ndarray | None = None) -> np.ndarray:
        """``[B, E]`` each model expert's weight for the next forecast of each track, in
        its window's ``context`` (default 0; the classical forecast has the rest)."""
        cams = self._cameras(cameras)
        rows = np.array([self._row_of.get(t, -1) for t in track_ids], dtype=np.int64)
        return self._weights(cams, rows, self._keys(cams, context))

    def _keys(self, cams: np.ndarray, context: np.ndarray | None) -> np.ndarray:
        """``[B]`` camera * contexts + context (``context`` None: 0)."""
        keys = cams * self._contexts
        return keys if context is None else keys + np.asarray(context, dtype=np.int64)

    def _weights(self, cams: np.ndarray, rows: np.ndarray, keys: np.ndarray,
                 sharpness: float | None = None) -> np.ndarray:
        """``[B, E]`` the model experts' weights (the classical forecast has the rest).

        A label style belongs to a camera, so the experts are weighed against each other by
        the camera's evidence alone: ``pi = softmax(-sharpness * E_camera)``; the model, their
        ``pi``-mixture, is weighed against the classical forecast as one expert is, by the
        evidence of the mixture's own point forecasts, the camera's in the window's context
        (``keys``: camera * contexts + context) and the track's:
        ``pi * sigmoid(prior - sharpness * (E_context + E_track))``, at ``config.sharpness``
        unless ``sharpness`` is given."""
        return self._weighed(cams, rows, keys, (
            self.config.sharpness if sharpness is None else sharpness,))[1][0]

    def _weighed(self, cams: np.ndarray, rows: np.ndarray, keys: np.ndarray,
                 sharpness: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """``([S, B, E] the experts' shares, [S, B, E] their weights)`` at each of ``S``
        sharpnesses (:meth:`_weights`), together."""
        c = self.config
        sharp = np.asarray(sharpness, dtype=float)[:, None]  # [S, 1]
        evidence = self._ctx_evidence[keys, 0] + np.where(rows >= 0, self._track_evidence[rows],
                                                       0.0)
        # (minimum of maximum: np.clip's values, fewer calls)
        z = np.minimum(np.maximum(c.prior - sharp * evidence, -50.0), 50.0)  # [S, B]
        shares = self._shares_at(cams, sharp)
        return shares, shares / (1.0 + np.exp(-z))[..., None]

    def _shares(self, cams: np.ndarray, sharpness: float | None = None) -> np.ndarray:
        """``[B, E]`` the experts' shares of the model: ``softmax(-sharpness *
        E_camera)`` over each one's camera evidence against the filter."""
        return self._shares_at(cams, np.array([[
            self.config.sharpness if sharpness is None else sharpness]]))[0]

    def _shares_at(self, cams: np.ndarray, sharp: np.ndarray) -> np.ndarray:
        """``[S, B, E]`` :meth:`_shares` at sharpnesses ``sharp [S, 1]``."""
        if self.experts == 1:
            return np.ones((sharp.shape[0], cams.size, 1))
        logits = -sharp[:, :, None] * self._cam_evidence  # per camera, then gathered
        share = np.exp(logits - logits.max(axis=2, keepdims=True))
        return (share / share.sum(axis=2, keepdims=True))[:, cams]

    def scales(self, cameras: Sequence[str], context: np.ndarray | None = None) -> np.ndarray:
        """``[B, N, 3]`` covariance scale per step of the model's core components, of the
        classical forecast's and of the model's other components in each camera and window
        ``context`` (default 0; :meth:`Recalibration.scales`)."""
        self._flush()
        return self._calibration.scales(self._keys(self._cameras(cameras), context))

    def tail_factors(self, cameras: Sequence[str], context: np.ndarray | None = None
                     ) -> np.ndarray:
        """``[B, N]`` factor on the weight of the model's components outside its core
        (:meth:`Recalibration.tail_factors`), per camera and ``context`` as :meth:`scales`."""
        self._flush()
        return self._calibration.tail_factors(self._keys(self._cameras(cameras), context))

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
        uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
        seen = (np.isfinite(uv[:, 0]) & np.isfinite(uv[:, 1])).tolist()
        known = [b for b, t in enumerate(track_ids) if seen[b] and t in self._row_of]
        if not known:
            return
        rows = np.array([self._row_of[track_ids[b]] for b in known])
        made = self._made_at[rows]
        steps = np.asarray(indices, dtype=np.int64)[known][:, None] - made
        # (steps 1 .. N: minus one, as unsigned, below N)
        r, slot = np.nonzero((made >= 0) & ((steps - 1).view(np.uint64) < self.horizon))
        if r.size == 0:  # (items in track order, then slot order)
            return
        k = steps[r, slot] - 1
        row = rows[r]
        truth = uv[known][r]  # [D, 2]
        forecast = row * self.horizon + slot  # into [R * N] (row, slot)
        difference = flat_steps(self._points)[forecast * self.horizon + k] - truth[:, None]
        errors = np.hypot(difference[..., 0], difference[..., 1])  # [D, 3 + E + J]
        keys = self._context.reshape(-1)[forecast]  # [D]
        cam = self._track_camera[row]
        terms = self._add_evidence(errors, cam, keys)
        evidence = self._track_evidence[rows]
        discounted(terms[:, 0], r, len(rows), self._track_decay, evidence, ordered=True)
        self._track_evidence[rows] = evidence
        self._score_final_steps(errors, k, cam, len(self._camera_index))
        if self.config.recalibrate:
            kept = np.flatnonzero(self._kept[row, slot])
            if kept.size:
                self._queue(Matured(  # (the region tests' budget per camera)
                    forecast[kept], k[kept], truth[kept], keys[kept],
                    keys[kept] // self._contexts, self._filter_index))

    def _add_evidence(self, errors: np.ndarray, cam: np.ndarray, keys: np.ndarray
                      ) -> np.ndarray:
        """Add matured steps' errors (``errors [D, 3 + E + J]``, of cameras ``cam`` and
        contexts ``keys``) to the camera's error level and to the evidence of the model (per
        camera and context), its experts (per camera) and the classical experts; returns the
        model's and its experts' scale-free terms ``[D, 1 (+ E)]`` against the classical
        forecast."""
        e_model, e_filter = errors[:, 0], errors[:, 1]
        C = len(self._camera_index)
        # the camera's error level, this call's steps included, makes the terms scale free
        mean_error = np.empty((errors.shape[0], 2))  # (and a count of one)
        np.add(e_model, e_filter, out=mean_error[:, 0])
        mean_error[:, 0] *= 0.5
        mean_error[:, 1] = 1.0
        discounted(mean_error, cam, C, self._camera_decay, self._cam_error)
        level = self._cam_error[cam, 0] / self._cam_error[cam, 1] + self.config.eps_px
        terms = errors[:, self._evidence_columns] - e_filter[:, None]
        terms /= (level * self.horizon)[:, None]
        mean_error[:, 0] = terms[:, 0]  # (reused: the model's term, and the count)
        by_key = [(mean_error, self._ctx_evidence)]  # (the classical experts' too: one decay)
        if self._bank and self.classical.decay == self._camera_decay:
            by_key.append(self.classical.terms(errors[:, 3 + self.experts:],
                                               level * self.horizon))
        elif self._bank:
            self.classical.score(errors[:, 3 + self.experts:], keys, level * self.horizon)
        discounted_together(by_key, keys, self._ctx_evidence.shape[0], self._camera_decay)
        if self.experts > 1:
            discounted(terms[:, 1:], cam, C, self._camera_decay, self._cam_evidence)
        return terms

    def _score_final_steps(self, errors: np.ndarray, k: np.ndarray, cam: np.ndarray,
                           cameras: int) -> None:
        """Add the matured forecasts' final-step errors (``errors [D, 3 + E + J]`` where ``k``
        is the last step) to their cameras' discounted sums (:meth:`camera_scores`)."""
        final = np.flatnonzero(k == self.horizon - 1)
        if final.size:
            values = np.concatenate([errors[final], np.ones((final.size, 1))], axis=1)
            discounted(values, cam[final], cameras, self._forecast_decay, self._cam_final)
            self._cam_forecasts += np.bincount(cam[final], minlength=cameras)

    def camera_scores(self) -> list[CameraScore]:
        """How each camera's forecasts have done, as the scoring measured them (causal: each
        forecast scored when its last step's truth arrived), cameras in order of first
        appearance, the experts under :attr:`expert_names`; with a classical bank, ``filter``
        is the fallback filter's and ``classical`` the classical forecast's error."""
        return camera_scores(self._camera_index, self._cam_final, self._cam_forecasts,
                             self._camera_weights(), self.expert_names, bool(self._bank),
                             self.config.camera_half_life)

    def _camera_weights(self) -> np.ndarray:
        """``[C, E]`` the experts' weights for a new track of each camera: over the contexts,
        as often as each context's steps were scored (context 0 before any)."""
        C, X = len(self._camera_index), self._contexts
        cams = np.repeat(np.arange(C), X)
        weights = self._weights(cams, np.full(cams.size, -1), np.arange(C * X))
        count = self._ctx_evidence[:, 1].reshape(C, X)
        share = np.where(count.sum(axis=1, keepdims=True) > 0, count, np.eye(X)[0])
        share = share / share.sum(axis=1, keepdims=True)
        return np.einsum('cx,cxe->ce', share, weights.reshape(C, X, self.experts))

    def _record(self, track_ids: Sequence[int], cameras: Sequence[str],
                indices: Sequence[int], model: Prediction, kalman: Prediction,
                context: np.ndarray | None, answer: bool,
                points: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """Record the forecasts as :meth:`combine` does (its arguments), their blends queued
        (:class:`KeptBlends`; ``answer``: to be answered; ``points``: the model's
        :meth:`expert_points`, or None to make them)."""
        if self._component_expert is not None and (
                self._component_expert.size != model.components):
            msg = (f'the model forecast has {model.components} components, the experts '
                   f'cover {self._component_expert.size}')
            raise UavPredictError(msg)
        self.classical.check(kalman)
        cams = self._cameras(cameras)
        rows = self._rows(track_ids, cams)
        keys = self._keys(cams, context)
        bank, shares, merged, filter_point = self.classical.merged(kalman, keys)
        own, each = points or self.expert_points(model)  # [B, N, K], [B, N, E, 2]
        expert_shares, weights, point = self._mixture(cams, rows, keys, model, kalman, shares,
                                                      merged, filter_point, own, each)
        slot = np.asarray(indices, dtype=np.int64) % self.horizon
        self._made_at[rows, slot] = indices
        self._context[rows, slot] = keys
        self._points[rows, slot] = np.concatenate(
            [weighted_mean(expert_shares[:, None], each)[:, :, None],
             filter_point[:, :, None], each, point[:, :, None], *bank], axis=2)
        self._filter_index = model.components
        keep = np.zeros(0, dtype=np.int64)
        if self.config.recalibrate:
            keep, self._cam_turn = round_robin(cams, self.config.calibration_per_call,
                                               self._cam_turn)
            self._kept[rows, slot] = False
            self._kept[rows[keep], slot[keep]] = True
            if model.components + 1 > self._kept_blends.components:
                self._flush()
                self._kept_blends.widen(model.components + 1)
        self._queue(Made(rows * self.horizon + slot, keep, answer, keys, weights, own, point,
                         model, kalman, shares, merged))

    def _mixture(self, cams: np.ndarray, rows: np.ndarray, keys: np.ndarray,
                 model: Prediction, kalman: Prediction, shares: np.ndarray | None,
                 merged: np.ndarray, filter_point: np.ndarray, own: np.ndarray,
                 points: np.ndarray) -> tuple[np.ndarray, ...]:
        """The model experts' shares and weights ``[B, E]`` and the point forecast ``[B, N,
        2]`` the blend is centred on (the classical forecast: ``kalman``, merged with
        ``shares`` into ``merged`` when they are given; its point ``filter_point``; the
        model's :meth:`expert_points` ``own`` and ``points``)."""
        c = self.config
        gentle = c.point_sharpness != c.sharpness  # the point blended more gently
        expert_shares, weighed = self._weighed(
            cams, rows, keys, (c.sharpness, c.point_sharpness) if gentle else (c.sharpness,))
        weights = weighed[0]  # [B, E]
        if gentle:  # centred on the gentler blend of the points
            point = (weighted_mean(weighed[1][:, None], points)
                     + classical_weight(weighed[1])[:, None, None] * filter_point)
        else:  # the mixture's mean
            blend = blended(weights, own, model, kalman if shares is None else
                            Prediction.gaussian(merged, merged_cov(kalman, shares, merged)),
                            self._component_expert)
            point = weighted_mean(blend.weight, blend.mean)
        return expert_shares[0], weights, point

    def expert_points(self, model: Prediction) -> tuple[np.ndarray, np.ndarray]:
        """``([B, N, K] each of the model's components' weight within its expert, [B, N, E,
        2] each expert's point forecast)`` of ``B`` model forecasts (the experts' mixtures)."""
        return expert_points(model.weight, model.mean_px, self._one_hot)

    def _blends(self, made: Sequence[Made]) -> Blends:
        """The blends of the forecasts of ``made``, their rows in order (one batch)."""
        return blends_of(made, self._component_expert)

    def _recalibrated(self, keys: np.ndarray, weight: np.ndarray, mean: np.ndarray,
                      point: np.ndarray, model: Prediction, kalman: Prediction,
                      tables: tuple[np.ndarray, np.ndarray] | None = None) -> Prediction:
        """The mixture with the tail factors and spread scales of each forecast's camera and
        context (``keys``) applied (``tables``: those, as :meth:`Recalibration.marked`;
        default: as they are now)."""
        K = model.components
        is_filter = np.arange(K + 1) == K
        tails, scales = tables or (self._calibration.tail_factors(keys),
                                   self._calibration.scales(keys))
        weight, mean, core = recalibrated_blend(weight, mean, is_filter, tails, point)
        factor = component_scales(scales, core, is_filter)
        cov = np.empty((*mean.shape[:3], 2, 2))  # [B, N, K + 1, 2, 2], rescaled
        scaled(model.cov_px2, factor[..., :K], cov[:, :, :K])
        scaled(kalman.cov_px2, factor[..., K:], cov[:, :, K:])
        return Prediction(mean, cov, weight)


def new_scoring(model: Predictor, config: SelfScoringConfig | None = None) -> SelfScoring:
    """A fresh :class:`SelfScoring` for ``model`` (with its experts and their names)."""
    return SelfScoring(model.horizon, config, getattr(model, 'component_expert', None),
                       getattr(model, 'expert_names', None))
