"""Constant-velocity Kalman filter in image space, vectorised over many tracks (``kalman_cv``).

Model, per frame (``dt = 1 frame``; units px and px/frame):

- state ``x = [u, u', v, v']`` (``[4]``), transition ``F`` = block-diag ``[[1, 1], [0, 1]]``;
- process noise ``Q`` (``[4, 4]``, px^2 per frame): the discrete white-noise-acceleration
  model per axis, ``filterpy.common.Q_discrete_white_noise(dim=2, dt=1, var=0.5)``, i.e.
  ``0.5 * [[1/4, 1/2], [1/2, 1]]``;
- observation ``z = H x`` with ``H = [[1, 0, 0, 0], [0, 0, 1, 0]]`` (``[2, 4]``) and noise
  ``R = 1.5^2 I`` px^2 (``[2, 2]``);
- initialisation from the first observation: ``x0 = [u0, 0, v0, 0]``,
  ``P0 = diag(R, 100, R, 100)`` (position as uncertain as one observation; velocity with a
  standard deviation of 10 px/frame, wide enough to be uninformative for Anti-UAV motion
  while keeping the first updates well conditioned). With this choice the filter reproduces
  the reference FDE figures on anti_uav410/val (34.0/43.4/52.9 px at 8/10/12 frames on all
  windows, 13.0/17.0/21.0 px on clean ones).

The filter updates on every observed point, then predicts ``horizon`` steps with growing
covariance. The predicted covariance is, by default, that of the next *observation*,
``H P H' + R``: the ground truth it is scored against is itself a noisy annotation.
``include_observation_noise=False`` gives ``H P H'`` (the target's true position), which is
slightly too narrow for noisy labels at short horizons (see test_kalman.py, which checks the
calibration of both on tracks drawn from the model).

Updates use the Joseph form, as filterpy's ``KalmanFilter.update`` does, so the vectorised
filter equals a loop of filterpy filters to rounding.

:meth:`KalmanCV.predict` never returns a non-finite value: finite but absurd observations
(``u = 1e300`` px) can overflow the extrapolation to inf, and such a forecast is an error
(:class:`~uav_predict.errors.UavPredictError` naming the tracks), not a prediction. Positions
within :data:`~uav_predict.data.annotations.MAX_COORDINATE_PX` (what the annotation readers and the
online tracker let through) never overflow.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from filterpy.common import Q_discrete_white_noise

from uav_common.configuration import require
from uav_predict.errors import UavPredictError
from uav_predict.predictors.base import ImageFrames, Prediction
from uav_predict.predictors.gaps import pattern_groups, present_rows
from uav_predict.predictors.last_point import check_observed

#: Forecast maps kept per pattern of missed frames (a few kB each; see KalmanCV._maps_of).
MAX_CACHED_PATTERNS = 4096


@dataclass(frozen=True)
class KalmanConfig:
    """Settings of :class:`KalmanCV` (see the module docstring for the model).

    Attributes:
        horizon: Future steps predicted.
        sigma_obs_px: Observation noise standard deviation, pixels.
        accel_var: White-noise acceleration variance ``sigma^2_CV``, (px/frame^2)^2.
        initial_velocity_var: Prior variance of each velocity component, (px/frame)^2.
        include_observation_noise: Predict ``H P H' + R`` (True) or ``H P H'`` (False).
    """

    horizon: int = 12
    sigma_obs_px: float = 1.5
    accel_var: float = 0.5
    initial_velocity_var: float = 100.0
    include_observation_noise: bool = True

    def __post_init__(self) -> None:
        require(isinstance(self.horizon, int) and self.horizon >= 1, 'horizon', self.horizon,
                'an integer >= 1')
        for name in ('sigma_obs_px', 'accel_var', 'initial_velocity_var'):
            value = getattr(self, name)
            require(isinstance(value, int | float) and bool(np.isfinite(value)) and value > 0,
                    name, value, 'a finite number > 0')
        require(isinstance(self.include_observation_noise, bool), 'include_observation_noise',
                self.include_observation_noise, 'true or false')


def cv_model(config: KalmanConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(F [4, 4], Q [4, 4], H [2, 4], R [2, 2])`` of the constant-velocity model."""
    F = np.kron(np.eye(2), np.array([[1.0, 1.0], [0.0, 1.0]]))
    Q = Q_discrete_white_noise(dim=2, dt=1.0, var=config.accel_var, block_size=2,
                               order_by_dim=True)
    H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    R = np.eye(2) * config.sigma_obs_px ** 2
    return F, Q, H, R


def initial_state(first_px: np.ndarray, config: KalmanConfig) -> tuple[np.ndarray, np.ndarray]:
    """``(x0 [B, 4], P0 [B, 4, 4])`` from ``[B, 2]`` first observations."""
    return initial_mean(first_px), initial_covariance(first_px.shape[0], config)


def initial_mean(first_px: np.ndarray) -> np.ndarray:
    """``x0 [B, 4]``: at the ``[B, 2]`` first observations, at rest."""
    x = np.zeros((first_px.shape[0], 4))
    x[:, 0], x[:, 2] = first_px[:, 0], first_px[:, 1]
    return x


def initial_covariance(count: int, config: KalmanConfig) -> np.ndarray:
    """``P0 [count, 4, 4]``: a position as uncertain as one observation, a wide velocity."""
    r = config.sigma_obs_px ** 2
    P0 = np.diag([r, config.initial_velocity_var, r, config.initial_velocity_var])
    return np.broadcast_to(P0, (count, 4, 4)).copy()


class KalmanCV:
    """Vectorised constant-velocity Kalman filter (``kalman_cv``)."""

    name = 'kalman_cv'
    min_observations = 1
    reads_gaps = True  # coasts through missed frames (uav_predict.predictors.gaps)

    def __init__(self, config: KalmanConfig | None = None) -> None:
        self.config = config or KalmanConfig()
        self.horizon = self.config.horizon
        self.F, self.Q, self.H, self.R = cv_model(self.config)
        #: Per pattern of detected frames: the forecast's linear map and covariance (_maps_of).
        self._maps: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def filter(self, observed_px: np.ndarray, present: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Posterior ``(x [B, 4], P [B, 4, 4])`` after the last frame of the window.

        Args:
            observed_px: ``[B, T, 2]`` pixel positions, oldest first; finite where
                ``present``.
            present: ``[T]`` the frames with a detection, the same for every track, or
                ``[B, T]`` each track's (None: all). A track's filter starts at its first
                and coasts (predicts without an update) through the others.
        """
        observed = check_observed(observed_px, self.min_observations, self.name,
                                  gaps=present is not None)
        B, T = observed.shape[:2]
        seen = (np.ones((B, T), dtype=bool) if present is None
                else np.broadcast_to(np.asarray(present, dtype=bool), (B, T)))
        return self._filter_rows(seen, np.where(seen[..., None], observed, 0.0), None)

    def _filter_rows(self, seen: np.ndarray, values: np.ndarray, pattern: np.ndarray | None
                     ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`filter` of rows ``values [R, T, 2]`` (zero where missed) that share
        patterns ``seen [U, T]`` (``pattern [R]``: each row's; None: row ``r`` has pattern
        ``r``): ``(x [R, 4], P [U, 4, 4])``. The covariance and gain depend on the pattern
        only, so they are computed once per pattern, the state once per row."""
        F, Q, H, R = self.F, self.Q, self.H, self.R

        def own(per_pattern: np.ndarray) -> np.ndarray:
            """Each row's entry of a per-pattern array."""
            return per_pattern if pattern is None else per_pattern[pattern]

        start = np.argmax(seen, axis=1)  # [U] each pattern's first detection
        x = initial_mean(values[np.arange(values.shape[0]), own(start)])  # [R, 4]
        P = initial_covariance(seen.shape[0], self.config)  # [U, 4, 4]
        identity = np.eye(4)
        same = bool((start == start[0]).all())
        for t in range(int(start.min()) + 1, seen.shape[1]):
            running = t > start  # [U] the pattern's filter has started
            x_next, P_next = x @ F.T, F @ P @ F.T + Q  # [R, 4], [U, 4, 4]
            x = x_next if same else np.where(own(running)[:, None], x_next, x)
            P = P_next if same else np.where(running[:, None, None], P_next, P)
            update = seen[:, t] & running
            if not update.any():
                continue
            PHt = P @ H.T  # [U, 4, 2]
            S = H @ PHt + R  # [U, 2, 2] innovation covariance, px^2
            K = np.linalg.solve(S, PHt.transpose(0, 2, 1)).transpose(0, 2, 1)  # [U, 4, 2]
            innovation = values[:, t] - x @ H.T  # [R, 2] px
            I_KH = identity - K @ H  # [U, 4, 4]
            x_post = x + np.einsum('bij,bj->bi', own(K), innovation)
            P_post = I_KH @ P @ I_KH.transpose(0, 2, 1) + K @ R @ K.transpose(0, 2, 1)
            if update.all():
                x, P = x_post, P_post
            else:
                x = np.where(own(update)[:, None], x_post, x)
                P = np.where(update[:, None, None], P_post, P)
        return x, P

    def forecast(self, x: np.ndarray, P: np.ndarray) -> Prediction:
        """Predict ``horizon`` steps ahead of posterior states ``x [B, 4]``, ``P [B, 4, 4]``."""
        return Prediction.gaussian(self._forecast_mean(x), self._forecast_cov(P))

    def _forecast_mean(self, x: np.ndarray) -> np.ndarray:
        """``[B, N, 2]`` the forecast positions of states ``x [B, 4]``."""
        mean = np.empty((x.shape[0], self.horizon, 2))
        for n in range(self.horizon):
            x = x @ self.F.T
            mean[:, n] = x @ self.H.T
        return mean

    def _forecast_cov(self, P: np.ndarray) -> np.ndarray:
        """``[B, N, 2, 2]`` the forecast covariances of posteriors ``P [B, 4, 4]``."""
        F, Q, H = self.F, self.Q, self.H
        cov = np.empty((P.shape[0], self.horizon, 2, 2))
        for n in range(self.horizon):
            P = F @ P @ F.T + Q
            cov[:, n] = H @ P @ H.T
        if self.config.include_observation_noise:
            cov += self.R
        return cov

    def _forecast_windows(self, observed: np.ndarray) -> Prediction:
        """The forecasts of ``observed [B, T, 2]`` (NaN rows: missed frames) as one product:
        complete windows with one map, windows with misses with each one's pattern's map over
        all ``T`` frames (zero rows for the missed ones), gathered per track."""
        B, T, _ = observed.shape
        N = self.horizon
        if np.isfinite(observed).all():
            ((gain, cov),) = self._maps_of([np.ones(T, dtype=bool)])  # [2T, N*2], [N, 2, 2]
            mean = (observed.reshape(B, 2 * T) @ gain).reshape(B, N, 1, 2)
            return Prediction(mean, np.broadcast_to(cov[:, None], (B, N, 1, 2, 2)).copy(),
                              np.ones((B, N, 1)))
        present = present_rows(observed, self.name)
        first, inverse = pattern_groups(present)
        patterns = present[first]  # [U, T]
        # a pattern's map starts at its first detection: the frames before it never count,
        # so windows padded to any width share their maps
        starts = np.argmax(patterns, axis=1).tolist()
        maps = self._maps_of([p[a:] for p, a in zip(patterns, starts, strict=True)])
        gains = np.zeros((len(maps), 2 * T, 2 * N))
        for u, ((gain, _), a) in enumerate(zip(maps, starts, strict=True)):
            gains[u, 2 * a:] = gain
        covs = np.stack([c for _, c in maps])[inverse]  # [B, N, 2, 2]
        values = np.where(present[..., None], observed, 0.0).reshape(B, 2 * T)
        mean = np.einsum('bi,bij->bj', values, gains[inverse]).reshape(B, N, 1, 2)
        return Prediction(mean, covs[:, :, None].copy(), np.ones((B, N, 1)))

    def _maps_of(self, patterns: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
        """The forecast's linear map and covariance for windows with detections at each of
        ``patterns`` (``[T_p]`` bool, a detection first): ``[2 T_p, N*2]`` (zero rows for the
        missed frames) and ``[N, 2, 2]``.

        The filter's gains and covariances do not depend on the data (``P`` evolves the same
        way for every track with the same frames detected), and the state starts at the first
        detection with zero velocity, so the forecast mean is a linear map of the observed
        values and its covariance a constant. The patterns not cached are computed together,
        from one filter pass over their unit vectors; the last :data:`MAX_CACHED_PATTERNS`
        are kept.
        """
        keys = [p.tobytes() for p in patterns]
        found = [self._maps.get(key) for key in keys]
        new = [u for u, made in enumerate(found) if made is None]
        if not new:
            return [made for made in found if made is not None]
        T = max(patterns[u].size for u in new)
        padded = np.zeros((len(new), T), dtype=bool)  # aligned at the end
        for p, u in enumerate(new):
            padded[p, T - patterns[u].size:] = patterns[u]
        counts = 2 * padded.sum(axis=1)  # unit vectors per pattern
        rows = np.repeat(np.arange(len(new)), counts)  # [R] each unit vector's pattern
        frames = np.concatenate([np.flatnonzero(p) for p in padded])  # [R / 2]
        slot = (frames[:, None] * 2 + np.arange(2)).reshape(-1)  # [R] its (frame, axis)
        basis = np.zeros((rows.size, T * 2))
        basis[np.arange(rows.size), slot] = 1.0
        x, P = self._filter_rows(padded, basis.reshape(-1, T, 2), rows)
        gains = self._forecast_mean(x).reshape(rows.size, -1)  # [R, N*2]
        covs = self._forecast_cov(P)  # [U, N, 2, 2]
        ends = np.cumsum(counts)
        for p, u in enumerate(new):
            lo, hi = ends[p] - counts[p], ends[p]
            full = np.zeros((2 * T, gains.shape[1]))
            full[slot[lo:hi]] = gains[lo:hi]
            computed = (full[2 * (T - patterns[u].size):], covs[p])
            if len(self._maps) >= MAX_CACHED_PATTERNS:
                del self._maps[next(iter(self._maps))]
            self._maps[keys[u]] = found[u] = computed
        return [made for made in found if made is not None]

    def predict(self, observed_px: np.ndarray, frames: ImageFrames | None = None
                ) -> Prediction:
        """See :class:`uav_predict.predictors.base.Predictor` (``frames`` is not used).

        Raises:
            UavPredictError: If ``observed_px`` violates the Predictor contract, or the
                forecast of a track is not finite (observations too large to extrapolate).
        """
        observed = check_observed(observed_px, self.min_observations, self.name, gaps=True)
        with np.errstate(over='ignore', invalid='ignore'):  # checked below instead
            prediction = self._forecast_windows(observed)
        bad = ~(np.isfinite(prediction.mean_px).all(axis=(1, 2, 3))
                & np.isfinite(prediction.cov_px2).all(axis=(1, 2, 3, 4)))
        if bad.any():
            tracks = np.flatnonzero(bad)
            largest = float(np.nanmax(np.abs(np.asarray(observed_px, float)[tracks])))
            msg = (f'{self.name}: forecast of track(s) {tracks[:10].tolist()} is not finite '
                   f'(observations up to {largest:.3g} px are too large to extrapolate)')
            raise UavPredictError(msg)
        return prediction
