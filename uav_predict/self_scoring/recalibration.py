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
"""

from __future__ import annotations

import math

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

#: The probability of a 2σ region of a 2-D Gaussian, and its chi-square (2 dof) quantile.
LEVEL = 0.954499736
CHI2_2SIGMA = -2.0 * math.log(1.0 - LEVEL)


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
        self._log_quantile = np.zeros((0, N))  # the model's core
        self._log_quantile_filter = np.zeros((0, N))  # the filter's Gaussian
        self._log_tail_spread = np.zeros((0, N))  # the tails' spread factor, for the HDR
        self._matured = np.zeros((0, N), dtype=np.int64)
        # [C, N, 2] discounted truths from outside the core, and predicted weight outside it
        self._tail = np.zeros((0, N, 2))
        self._hdr_turn = np.zeros(0, dtype=np.int64)  # whose turn for the region test
        self._hdr_calls = 0  # turns the region test's draws
        self._tails: np.ndarray | None = None  # :meth:`_tail_table` until the tails change

    def add_camera(self) -> None:
        """Room for one more camera, uncalibrated."""
        N, start = self.horizon, math.log(CHI2_2SIGMA)
        self._log_quantile = np.vstack([self._log_quantile, np.full((1, N), start)])
        self._log_quantile_filter = np.vstack([self._log_quantile_filter,
                                               np.full((1, N), start)])
        self._log_tail_spread = np.vstack([self._log_tail_spread, np.zeros((1, N))])
        self._matured = np.vstack([self._matured, np.zeros((1, N), dtype=np.int64)])
        self._tail = np.vstack([self._tail, np.zeros((1, N, 2))])
        self._hdr_turn = np.append(self._hdr_turn, 0)
        self._tails = None

    def scales(self, cams: np.ndarray) -> np.ndarray:
        """``[B, N, 3]`` covariance scale per step of the model's core components, of the
        filter's and of the model's other components (its tails: the core's times the
        factor from the blend's region); 1 until calibrated, or without ``recalibrate``."""
        return self._scale_table()[cams]

    def tail_factors(self, cams: np.ndarray) -> np.ndarray:
        """``[B, N]`` factor on the weight of the model's components outside its mixture's
        core: the realised share of truths from outside it over the predicted share (1 until
        calibrated, or without ``recalibrate``; within ``scale_bounds``)."""
        return self._tail_table()[cams]

    def _scale_table(self) -> np.ndarray:
        """:meth:`scales` of every camera, ``[C, N, 3]``."""
        c = self.config
        if not c.recalibrate:
            return np.ones((*self._matured.shape, 3))
        core = self._log_quantile
        log_q = np.stack([core, self._log_quantile_filter, core + self._log_tail_spread],
                         axis=-1)
        low, high = c.scale_bounds  # (minimum of maximum: np.clip's values, fewer calls)
        scale = np.minimum(np.maximum(np.exp(log_q) / CHI2_2SIGMA, low), high)
        return np.where(self._matured[:, :, None] >= c.min_calibration, scale, 1.0)

    def _tail_table(self) -> np.ndarray:
        """:meth:`tail_factors` of every camera, ``[C, N]`` (kept until the tails' counts
        change: the region test and the next forecast read the same one; read only)."""
        if self._tails is None:
            c = self.config
            if not c.recalibrate:
                self._tails = np.ones(self._matured.shape)
            else:
                low, high = c.scale_bounds
                factor = np.minimum(np.maximum(
                    (self._tail[..., 0] + 1e-3) / (self._tail[..., 1] + 1e-3), low), high)
                self._tails = np.where(self._matured >= c.min_calibration, factor, 1.0)
            self._tails.flags.writeable = False
        return self._tails

    def score(self, truth: np.ndarray, mean: np.ndarray, cov: np.ndarray, weight: np.ndarray,
              filter_index: int, k: np.ndarray, cam: np.ndarray,
              budget_group: np.ndarray | None = None) -> None:
        """Score ``D`` matured steps: ``truth [D, 2]`` against the unscaled blends they
        mature (``mean [D, K, 2]``, ``cov [D, K, 2, 2]``, ``weight [D, K]``, the filter's
        component at ``filter_index``), of step ``k`` and camera ``cam`` (``[D]`` each;
        ``budget_group``: what shares one ``hdr_per_call`` budget, default ``cam``: e.g. a
        camera's several calibration units, so that they cost what one does)."""
        self._score_experts(truth, mean, cov, weight, filter_index, k, cam)
        turns, self._hdr_turn = round_robin(cam if budget_group is None else budget_group,
                                            self.config.hdr_per_call, self._hdr_turn)
        self._score_blend(truth[turns], mean[turns], cov[turns], weight[turns], filter_index,
                          k[turns], cam[turns])

    def _score_experts(self, truth: np.ndarray, mean: np.ndarray, cov: np.ndarray,
                       weight: np.ndarray, fi: int, k: np.ndarray, cam: np.ndarray) -> None:
        C, N, rate = self._matured.shape[0], self.horizon, self.config.calibration_rate
        self._tails = None  # the tails' counts and the matured counts change below
        weight = weight.copy()  # the model's mixture alone
        weight[:, fi] = 0.0
        weight /= np.maximum(weight.sum(axis=1, keepdims=True), 1e-300)
        d2, outside, core, d2_each = core_distance(truth, mean, cov, weight)
        d2_filter = d2_each[:, fi]
        # how often the truth came from outside the core, against how often the mixture
        # said it would: the light components' weight is scaled by the ratio
        expected = np.where(core, 0.0, weight).sum(axis=1)
        group = cam * N + k
        discounted(np.stack([outside, expected], axis=1), group, C * N, self.decay,
                   self._tail.reshape(-1, 2))
        # Robbins-Monro on each step's log quantile of the distance (against its value
        # before this call): up by rate*level when outside, down by rate*(1 - level) inside;
        # its fixed point is the level's quantile. For the model, over the truths that came
        # from its core (the others are the tails' business); for the filter, over all.
        for log_quantile, distance, count in ((self._log_quantile, d2, 1.0 - outside),
                                              (self._log_quantile_filter, d2_filter, 1.0)):
            above = distance > np.exp(log_quantile[cam, k])
            np.add.at(log_quantile, (cam, k), rate * count * np.where(above, LEVEL, LEVEL - 1.0))
        np.add.at(self._matured, (cam, k), 1)

    def _score_blend(self, truth: np.ndarray, mean: np.ndarray, cov: np.ndarray,
                     weight: np.ndarray, fi: int, k: np.ndarray, cam: np.ndarray) -> None:
        """Robbins-Monro on the tails' factor, from whether the truths lie in the 2σ
        highest-density regions of their forecasts as they would be made now."""
        if truth.shape[0] == 0:
            return
        is_filter = np.arange(weight.shape[1]) == fi
        forecast_weight, forecast_mean, core = recalibrated_blend(
            weight, mean, is_filter, self._tail_table()[cam, k], weighted_mean(weight, mean))
        # (in place: this call's copy of the stored covariances)
        scaled(cov, component_scales(self._scale_table()[cam, k], core, is_filter), cov)
        self._hdr_calls += 1
        outside = outside_hdr(truth, forecast_mean, cov, forecast_weight, LEVEL,
                              hdr_draws(self._hdr_calls))
        # each truth counts by what the tails can move: their share of the blend's mass, up
        # to the mass the region leaves out (a blend the filter leads moves nothing)
        tail_mass = np.where(core | is_filter, 0.0, forecast_weight).sum(axis=1)
        count = np.minimum(tail_mass / (1.0 - LEVEL), 1.0)
        np.add.at(self._log_tail_spread, (cam, k), self.config.calibration_rate * count
                  * np.where(outside, LEVEL, LEVEL - 1.0))
