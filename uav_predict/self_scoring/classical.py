"""The classical experts of self-scoring: the fallback filter and a bank of cheap forecasters,
weighed per camera and window context.

A user comparing tools will not stop at the paper's filter: holding the last point wins on
cameras whose labels glitch and slew, a CV filter with less process noise on slow, tiny
targets, a line on smooth, fast ones. So beside the fallback filter (always expert 0) the
classical side holds the members named in ``SelfScoringConfig.classical``
(:data:`CLASSICAL_EXPERTS`: CV filters across process noise, the least-squares line, the last
point), each forecasting the same window as the filter, vectorised.

Each forecast gets a *context* read from its window (:func:`window_contexts`: how irregular
the observed motion is, scale free), because which expert wins depends on what the window
shows (an observed jump is a glitch or a slew far more often than a manoeuvre on some
cameras, and never on others). Per camera and context, each expert's evidence is the
discounted sum of its scale-free errors (each matured step's error over the camera's error
level, ``1/N`` per step, as the model's), and its share is
``softmax(-classical_sharpness * evidence)``. The classical forecast is the moment-matched
Gaussian of the experts' Gaussians with those shares (mean and covariance of the mixture
kept): one Gaussian, which self-scoring weighs against the model, and recalibrates, as it did
the filter alone. Measured in docs/SELF_SCORING.md.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from uav_predict.errors import UavPredictError
from uav_predict.predictors.base import Prediction, Predictor, weighted_mean
from uav_predict.predictors.gaps import fill_interior
from uav_predict.predictors.kalman import KalmanConfig, KalmanCV
from uav_predict.predictors.last_point import LastPoint, LastPointConfig
from uav_predict.predictors.linear import LinearConfig, LinearLeastSquares
from uav_predict.self_scoring.config import SelfScoringConfig
from uav_predict.self_scoring.kernels import discounted

CLASSICAL_EXPERTS: dict[str, Callable[[int], Predictor]] = {
    'kalman_cv_q0.05': lambda horizon: KalmanCV(KalmanConfig(horizon=horizon, accel_var=0.05)),
    'kalman_cv_q5': lambda horizon: KalmanCV(KalmanConfig(horizon=horizon, accel_var=5.0)),
    'linear': lambda horizon: LinearLeastSquares(LinearConfig(horizon=horizon)),
    'last_point': lambda horizon: LastPoint(LastPointConfig(horizon=horizon)),
}
"""The bank members ``SelfScoringConfig.classical`` can name (the fallback filter is always
there too): the paper's CV filter with a tenth and ten times its process noise
(``accel_var``, px²/frame⁴), the least-squares line, the last point."""

#: px added to the window's median step in :func:`window_contexts` (a hovering target's
#: steps are label noise: its second differences are not jumps)
CONTEXT_FLOOR_PX = 0.5


def window_contexts(batch: np.ndarray, edges: Sequence[float]) -> np.ndarray:
    """``[B]`` the context (``0 .. len(edges)``) of each window ``batch [B, W, 2]`` px (NaN:
    missed frames): where ``r = max |second difference| / (median |step| + 0.5 px)`` falls
    among ``edges`` (increasing). The holes between detections are read as the straight line
    between them (:func:`~uav_predict.predictors.gaps.fill_interior`), so a jump next to a
    missed frame is still a jump; frames before the first or after the last detection are
    left out. A window with fewer than three frames from its first to its last detection is
    context 0."""
    if not edges:
        return np.zeros(batch.shape[0], dtype=np.int64)
    batch = fill_interior(batch)
    steps = np.hypot(*np.moveaxis(np.diff(batch, axis=1), -1, 0))  # [B, W - 1]
    second = np.hypot(*np.moveaxis(np.diff(batch, 2, axis=1), -1, 0))  # [B, W - 2]
    if np.isfinite(batch).all():
        median, largest = np.median(steps, axis=1), second.max(axis=1, initial=0.0)
    else:
        median = row_nanmedian(steps)  # (all-NaN rows: context 0 below)
        largest = np.where(np.isfinite(second), second, 0.0).max(axis=1, initial=0.0)
    ratio = np.where(np.isfinite(median), largest / (np.nan_to_num(median) + CONTEXT_FLOOR_PX),
                     0.0)
    return np.digitize(ratio, np.asarray(edges, dtype=float)).astype(np.int64)


def row_nanmedian(values: np.ndarray) -> np.ndarray:
    """``[B]`` each row's median of ``values [B, W]`` over its finite entries (NaN for a row
    without one): ``np.nanmedian(values, axis=1)`` to the bit, without its masked-array
    path, which costs several times more on small rows."""
    if values.shape[1] == 0:
        return np.full(values.shape[0], np.nan)
    ordered = np.sort(values, axis=1)  # NaN last
    count = np.isfinite(values).sum(axis=1)
    low = np.take_along_axis(ordered, (np.maximum(count - 1, 0) // 2)[:, None], axis=1)[:, 0]
    high = np.take_along_axis(ordered, (count // 2)[:, None], axis=1)[:, 0]
    middle = np.where(count % 2 == 1, low, (low + high) / 2)
    return np.where(count > 0, middle, np.nan)


def merged_gaussian(forecasts: Prediction, shares: np.ndarray) -> Prediction:
    """The one Gaussian per step with the mean and covariance of the mixture of
    ``forecasts``' components (``[B, N, J]``, one per expert) with ``shares [B, J]``."""
    mean = merged_mean(forecasts, shares)
    return Prediction.gaussian(mean, merged_cov(forecasts, shares, mean))


def merged_mean(forecasts: Prediction, shares: np.ndarray) -> np.ndarray:
    """``[B, N, 2]`` the mean of :func:`merged_gaussian`."""
    return weighted_mean(shares[:, None, :], forecasts.mean_px)  # (shares broadcast over N)


def merged_cov(forecasts: Prediction, shares: np.ndarray, mean: np.ndarray) -> np.ndarray:
    """``[B, N, 2, 2]`` the covariance of :func:`merged_gaussian`, its ``mean`` given."""
    B, N, J, _ = forecasts.mean_px.shape
    weight = np.broadcast_to(shares[:, None, :], (B, N, J))
    diff = forecasts.mean_px - mean[:, :, None, :]  # [B, N, J, 2]
    cov = np.empty((B, N, 2, 2))
    for x, y in ((0, 0), (0, 1), (1, 1)):  # entry by entry: the inner loop runs along J
        np.einsum('bnj,bnj->bn', weight,
                  forecasts.cov_px2[..., x, y] + diff[..., x] * diff[..., y], out=cov[..., x, y])
    cov[..., 1, 0] = cov[..., 0, 1]
    return cov


class ClassicalPool:
    """The classical experts' forecasts, contexts, evidence and shares (module doc).

    Args:
        horizon: Steps ``N`` of every forecast.
        config: Settings (``classical``, ``context_edges``, ``classical_sharpness``,
            ``camera_half_life``).

    Raises:
        UavPredictError: On a member name that is not in :data:`CLASSICAL_EXPERTS`.
    """

    def __init__(self, horizon: int, config: SelfScoringConfig) -> None:
        unknown = [n for n in config.classical if n not in CLASSICAL_EXPERTS]
        if unknown:
            msg = (f'unknown classical expert(s) {", ".join(unknown)} (known: '
                   f'{", ".join(CLASSICAL_EXPERTS)})')
            raise UavPredictError(msg)
        self.horizon = horizon
        self.config = config
        self.members = tuple(CLASSICAL_EXPERTS[n](horizon) for n in config.classical)
        self.names = ('filter', *config.classical)
        self.contexts = len(config.context_edges) + 1
        self._decay = 0.5 ** (1.0 / (config.camera_half_life * horizon))
        # [C * X, J] each expert's discounted scale-free error per camera and context
        self._evidence = np.zeros((0, len(self.names)))

    @property
    def experts(self) -> int:
        """``J``: the filter and the bank's members."""
        return len(self.names)

    def add_camera(self) -> None:
        """Room for one more camera's contexts (no evidence yet)."""
        self._evidence = np.vstack([self._evidence, np.zeros((self.contexts, self.experts))])

    def forecasts(self, batch: np.ndarray, filtered: Prediction
                  ) -> tuple[Prediction, np.ndarray]:
        """``(the experts' forecasts [B, N, J] (the filter's, then each member's Gaussian),
        [B] the windows' contexts)`` of the windows ``batch [B, W, 2]`` px the filter made
        ``filtered`` of. A member's forecast that fails or is not finite is replaced by the
        filter's (then it cannot win or lose on that window)."""
        B, N = filtered.weight.shape[:2]
        J = self.experts
        mean, cov = np.empty((B, N, J, 2)), np.empty((B, N, J, 2, 2))
        mean[:, :, 0], cov[:, :, 0] = filtered.mean_px[:, :, 0], filtered.cov_px2[:, :, 0]
        for j, member in enumerate(self.members, start=1):
            try:
                with np.errstate(over='ignore', invalid='ignore'):  # (replaced below)
                    made = member.predict(batch)
            except UavPredictError:
                made = filtered
            mean[:, :, j], cov[:, :, j] = made.mean_px[:, :, 0], made.cov_px2[:, :, 0]
        if not (np.isfinite(mean).all() and np.isfinite(cov).all()):  # (never, in practice)
            bad = np.logical_not(np.logical_and(np.isfinite(mean).all(axis=(1, 3)),
                                                np.isfinite(cov).all(axis=(1, 3, 4))))
            mean = np.where(bad[:, None, :, None], mean[:, :, :1], mean)  # [B, J] bad
            cov = np.where(bad[:, None, :, None, None], cov[:, :, :1], cov)
        joined = Prediction(mean, cov, np.full((B, N, J), 1.0 / J))
        return joined, window_contexts(batch, self.config.context_edges)

    def check(self, forecasts: Prediction) -> None:
        """Refuse classical ``forecasts`` that are neither the bank's (one component per
        expert) nor the filter's alone.

        Raises:
            UavPredictError: On any other component count.
        """
        if forecasts.components not in (1, self.experts):
            msg = (f'{forecasts.components} classical forecasts for a pool of '
                   f'{self.experts} (or the filter alone)')
            raise UavPredictError(msg)

    def merged(self, forecasts: Prediction, keys: np.ndarray
               ) -> tuple[list[np.ndarray], np.ndarray | None, np.ndarray, np.ndarray]:
        """What self-scoring reads of the classical ``forecasts`` (the bank's, or the filter's
        alone: then every expert forecasts it) at ``keys [B]``: ``(each expert's point
        [B, N, J, 2] in a list, empty without a bank; their shares [B, J], None for the
        filter's alone; the classical forecast's mean [B, N, 2]; its point, bit for bit its
        one Gaussian's)``."""
        bank = self.experts if self.experts > 1 else 0
        if bank and forecasts.components == bank:  # the points, then their merge
            shares = self.shares(keys)
            mean = merged_mean(forecasts, shares)  # [B, N, 2]
            return [forecasts.mean_px], shares, mean, mean + 0.0
        points = [np.repeat(forecasts.mean_px, bank, axis=2)] if bank else []
        return points, None, forecasts.mean_px[:, :, 0], forecasts.point_px()

    def shares(self, keys: np.ndarray) -> np.ndarray:
        """``[B, J]`` the experts' shares at ``keys [B]`` (camera * contexts + context)."""
        logits = -self.config.classical_sharpness * self._evidence[keys]
        share = np.exp(logits - logits.max(axis=1, keepdims=True))
        return share / share.sum(axis=1, keepdims=True)

    def score(self, errors: np.ndarray, keys: np.ndarray, scale: np.ndarray) -> None:
        """Add matured steps' errors ``[D, J]`` px, each divided by ``scale [D]`` (the
        camera's error level times ``N``), to the evidence at ``keys [D]``."""
        if errors.shape[0]:
            values, state = self.terms(errors, scale)
            discounted(values, keys, state.shape[0], self._decay, state)

    def terms(self, errors: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(values, state)``: what :meth:`score` adds, and to what (for a
        :func:`~uav_predict.self_scoring.kernels.discounted_together` with other sums over
        the same keys and :attr:`decay`)."""
        return errors / scale[:, None], self._evidence

    @property
    def decay(self) -> float:
        """The discount per matured step of the evidence."""
        return self._decay
