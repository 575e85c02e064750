"""How far a tuned constant-velocity filter could beat the default one on a data set.

Usage: uav-predict cv-ceiling DATA [DATA ...] [--subset clean|all] [--horizon 12]
[--folds 5]

DATA is an Anti-UAV annotation file or folder, or a uav_synth dataset folder. On the windows of
the evaluation protocol, two families of linear extrapolators are searched *in hindsight, on
DATA itself*, for the lowest mean FDE at ``--horizon``: the constant-velocity Kalman filter
over ``accel_var`` (1e-4 ... 1e4 px^2/frame^4) with its forecast displacement scaled by ``f``
(0 ... 1.3), and an exponentially weighted least-squares line (lambda 0.2 ... 1.0) scaled the
same way. Their FDE ratios to the default filter are ceilings (at most 1: the grid holds the
default), not forecasts. A wider family, every map linear in the 8 observed points as a
residual on the default forecast (ridge regression in the forecast's along/across frame), is
fitted with ``--folds``-fold cross-validation and scored out of fold: what a general linear
predictor fitted to DATA achieves on windows it has not seen. A diagnostic: nothing here
trains or chooses a model. Method in full: docs/EVALUATION.md ("Diagnostics").
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uav_predict.data.windows import cut_windows
from uav_predict.errors import UavPredictError
from uav_predict.evaluation import load_tracks
from uav_predict.predictors.kalman import KalmanConfig, KalmanCV

HORIZONS = (8, 10, 12)
ACCEL_VARS = tuple(sorted({*np.geomspace(1e-4, 1e4, 33).tolist(), KalmanConfig().accel_var}))
FACTORS = tuple(np.round(np.arange(0.0, 1.3001, 0.05), 2).tolist())
LAMBDAS = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)


@dataclass(frozen=True)
class Setting:
    """One searched extrapolator and its FDE ratios to the default filter at HORIZONS."""

    family: str
    parameter: float
    factor: float
    ratios: tuple[float, ...]

    def describe(self) -> str:
        name = 'accel_var' if self.family == 'kalman_cv' else 'lambda'
        ratios = ' / '.join(f'{r:.3f}' for r in self.ratios)
        return (f'{self.family} {name} {self.parameter:.4g}, factor {self.factor:.2f}: '
                f'ratio {ratios}')


def weighted_line(observed_px: np.ndarray, lam: float, horizon: int) -> np.ndarray:
    """``[W, horizon, 2]`` extrapolation of the least-squares line with weights ``lam**age``."""
    T = observed_px.shape[1]
    t = np.arange(T, dtype=float)
    sqrt_w = np.sqrt(lam ** (T - 1 - t))
    design = np.stack([t, np.ones(T)], axis=1) * sqrt_w[:, None]  # [T, 2]
    last = observed_px[:, -1]
    targets = (observed_px - last[:, None]).transpose(1, 0, 2).reshape(T, -1) * sqrt_w[:, None]
    coef = np.linalg.lstsq(design, targets, rcond=None)[0]  # [2, W*2]
    future_t = np.arange(T, T + horizon, dtype=float)
    line = np.stack([future_t, np.ones(horizon)], axis=1) @ coef  # [horizon, W*2]
    return line.reshape(horizon, -1, 2).transpose(1, 0, 2) + last[:, None]


def search(observed_px: np.ndarray, future_px: np.ndarray) -> tuple[np.ndarray, list[Setting]]:
    """``(default FDE at HORIZONS, every searched setting)``."""
    steps = np.array(HORIZONS) - 1
    last = observed_px[:, -1][:, None]
    truth = future_px[:, steps]

    def fde(forecast: np.ndarray) -> np.ndarray:
        return np.linalg.norm(forecast[:, steps] - truth, axis=2).mean(axis=0)

    base = fde(KalmanCV(KalmanConfig(horizon=max(HORIZONS))).predict(observed_px).point_px())
    settings = []
    forecasts = [('kalman_cv', v, KalmanCV(KalmanConfig(horizon=max(HORIZONS), accel_var=v))
                  .predict(observed_px).point_px()) for v in ACCEL_VARS]
    forecasts += [('weighted_line', lam, weighted_line(observed_px, lam, max(HORIZONS)))
                  for lam in LAMBDAS]
    for family, parameter, forecast in forecasts:
        for factor in FACTORS:
            ratios = fde(last + factor * (forecast - last)) / base
            settings.append(Setting(family, parameter, factor, tuple(ratios.tolist())))
    return base, settings


RIDGE_PENALTIES = tuple(10.0 ** k for k in range(-2, 7))


def linear_map_ceiling(observed_px: np.ndarray, future_px: np.ndarray, folds: int
                       ) -> tuple[list[float], list[float]]:
    """``(FDE ratio to the default filter, chosen penalty)`` at HORIZONS of the best
    cross-validated linear map of the observed points (see the module docstring)."""
    count = observed_px.shape[0]
    if count < 2 * folds:
        msg = f'{count} windows are too few for {folds}-fold cross-validation'
        raise UavPredictError(msg)
    forecast = KalmanCV(KalmanConfig(horizon=max(HORIZONS))).predict(observed_px).point_px()
    last = observed_px[:, -1]
    parts = np.array_split(np.arange(count), folds)
    ratios, penalties = [], []
    for h in HORIZONS:
        guess = forecast[:, h - 1]
        along = guess - last
        length = np.linalg.norm(along, axis=1, keepdims=True)
        u = np.where(length > 1e-9, along / np.maximum(length, 1e-9), [1.0, 0.0])
        v = np.stack([-u[:, 1], u[:, 0]], axis=1)
        relative = observed_px - last[:, None]
        X = np.concatenate([(relative * u[:, None]).sum(2), (relative * v[:, None]).sum(2)],
                           axis=1)  # [W, 2T]
        offset = future_px[:, h - 1] - guess
        Y = np.stack([(offset * u).sum(1), (offset * v).sum(1)], axis=1)  # [W, 2]
        base = np.linalg.norm(offset, axis=1).mean()
        best = (np.inf, np.nan)
        for penalty in RIDGE_PENALTIES:
            predicted = np.zeros_like(Y)
            for held in parts:
                fit = np.setdiff1d(np.arange(count), held)
                A = X[fit]
                coef = np.linalg.solve(A.T @ A + penalty * np.eye(A.shape[1]), A.T @ Y[fit])
                predicted[held] = X[held] @ coef
            best = min(best, (float(np.linalg.norm(predicted - Y, axis=1).mean()), penalty))
        ratios.append(best[0] / base)
        penalties.append(best[1])
    return ratios, penalties


def ceiling_report(path: str | Path, *, subset: str = 'clean', horizon: int = 12,
                   folds: int = 5) -> list[str]:
    """The ceilings of one data set, as printed lines (see the module docstring).

    Args:
        path: An Anti-UAV annotation file or folder, or a uav_synth dataset folder.
        subset: ``'clean'`` or ``'all'`` windows.
        horizon: One of :data:`HORIZONS`, where the best setting of each family is chosen.
        folds: Cross-validation folds of the linear-map ceiling (>= 2).

    Raises:
        UavPredictError: For a bad option, no window of ``subset``, or too few windows for
            ``folds``.
        AnnotationError / DatasetFormatError: For missing or malformed data.
    """
    if folds < 2:
        msg = f'--folds must be at least 2, got {folds}'
        raise UavPredictError(msg)
    if subset not in ('clean', 'all') or horizon not in HORIZONS:
        msg = f'--subset must be clean or all and --horizon one of {HORIZONS}'
        raise UavPredictError(msg)
    tracks, description = load_tracks(path)
    windows = cut_windows(tracks)
    chosen = windows.clean if subset == 'clean' else np.ones(len(windows.clean), bool)
    if not chosen.any():
        msg = f'{path}: no {subset} windows of 8 + 12 frames'
        raise UavPredictError(msg)
    base, settings = search(windows.observed_px[chosen], windows.future_px[chosen])
    at = HORIZONS.index(horizon)
    lines = [f'{description}: {int(chosen.sum())} {subset} windows; default Kalman filter FDE '
             + ' / '.join(f'{v:.2f}' for v in base) + ' px at ' + '/'.join(map(str, HORIZONS))]
    for family in ('kalman_cv', 'weighted_line'):
        best = min((s for s in settings if s.family == family), key=lambda s: s.ratios[at])
        lines.append(f'  best at {horizon}: {best.describe()}')
    floor = [min(s.ratios[i] for s in settings) for i in range(len(HORIZONS))]
    lines.append('  ceiling (best setting per horizon): ratio '
                 + ' / '.join(f'{r:.3f}' for r in floor))
    ratios, penalties = linear_map_ceiling(windows.observed_px[chosen],
                                           windows.future_px[chosen], folds)
    lines.append(f'  linear map of the observed points ({folds}-fold cross-validated, penalty '
                 + ' / '.join(f'{p:g}' for p in penalties) + '): ratio '
                 + ' / '.join(f'{r:.3f}' for r in ratios))
    return lines
