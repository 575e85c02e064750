"""How far a tuned constant-velocity filter could beat the default one on a data set.

Usage: python scripts/cv_ceiling.py DATA [DATA ...] [--subset clean|all] [--horizon 12]

DATA is an Anti-UAV annotation file or folder, or a uav_synth dataset folder. On the windows of
the evaluation protocol (8 observed + 12 future frames, stride 5; ``--subset`` picks the clean
or all windows), two families of linear extrapolators are searched *in hindsight, on DATA
itself*, for the setting with the lowest mean final displacement error at ``--horizon``:

* the constant-velocity Kalman filter with white-noise acceleration variance ``accel_var``
  (1e-4 ... 1e4 px^2/frame^4, plus the default 0.5), its forecast displacement scaled by a
  factor ``f`` (0 ... 1.3; ``f < 1`` damps: the target slows down or a camera re-centres it);
* an exponentially weighted least-squares line through the observed points (weight
  ``lambda ** age``, lambda 0.2 ... 1.0), scaled the same way.

Printed: the default filter's FDE at 8 / 10 / 12 frames, and the FDE ratio (tuned / default)
of the best setting of each family, plus the lowest ratio of any setting at each horizon on
its own. Because the choice is made on the data it is scored on, these are ceilings, not
forecasts: no constant-velocity filter, however tuned, does better on DATA. A model that
must beat the default filter by more than the ceiling has to predict what no linear
extrapolation of the 8 observed points can (turns, speed changes). The grid includes the
default filter with ``f = 1``, so every ratio is at most 1. A diagnostic: nothing here is
used to train or to choose a model.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np

from uav_predict.errors import UavPredictError
from uav_predict.evaluation import load_tracks
from uav_predict.predictors.kalman import KalmanConfig, KalmanCV
from uav_predict.windows import cut_windows
from uav_synth.errors import UavSynthError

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


def report(path: str, subset: str, horizon: int) -> dict[str, Setting]:
    """Print the ceilings of one data set; returns the best setting of each family."""
    tracks, description = load_tracks(path)
    windows = cut_windows(tracks)
    chosen = windows.clean if subset == 'clean' else np.ones(len(windows.clean), bool)
    if not chosen.any():
        raise UavPredictError(f'{path}: no {subset} windows of 8 + 12 frames')
    base, settings = search(windows.observed_px[chosen], windows.future_px[chosen])
    at = HORIZONS.index(horizon)
    print(f'{description}: {int(chosen.sum())} {subset} windows; default Kalman filter FDE '
          + ' / '.join(f'{v:.2f}' for v in base) + ' px at ' + '/'.join(map(str, HORIZONS)))
    best = {}
    for family in ('kalman_cv', 'weighted_line'):
        best[family] = min((s for s in settings if s.family == family),
                           key=lambda s: s.ratios[at])
        print(f'  best at {horizon}: {best[family].describe()}')
    floor = [min(s.ratios[i] for s in settings) for i in range(len(HORIZONS))]
    print('  ceiling (best setting per horizon): ratio '
          + ' / '.join(f'{r:.3f}' for r in floor))
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('data', nargs='+')
    parser.add_argument('--subset', choices=('clean', 'all'), default='clean')
    parser.add_argument('--horizon', type=int, choices=HORIZONS, default=12,
                        help='horizon the best setting of each family is chosen at')
    args = parser.parse_args()
    try:
        for path in args.data:
            report(path, args.subset, args.horizon)
    except (UavPredictError, UavSynthError, OSError) as exc:
        parser.exit(2, f'error: {exc}\n')


if __name__ == '__main__':
    main()
