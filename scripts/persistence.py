"""How much of the constant-velocity forecast comes true: the motion persistence of a data set.

Usage: python scripts/persistence.py DATA [DATA ...] [--horizon 12]

DATA is an Anti-UAV annotation file or folder, or a uav_synth dataset folder. On the clean
windows of the evaluation protocol (8 observed + 12 future frames, stride 5), the Kalman
filter's forecast displacement ``d`` (last observed point to forecast at ``--horizon``) is
compared with the true displacement ``t``; the least-squares factor ``a = sum(t . d) /
sum(d . d)`` says how much of the extrapolated motion continues (1: constant velocity holds;
0: the target stops, as when a camera re-centres it). Printed: ``a`` over all clean windows,
per speed bin (median observed step) and per observed speed change (last three steps over the
first three), and the quantiles of ``a`` per sequence (sequences with at least 20 clean
windows). A diagnostic for synthetic-vs-real comparisons; it never fits anything.
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np

from uav_predict.evaluation import load_tracks
from uav_predict.predictors.kalman import KalmanCV
from uav_predict.windows import cut_windows

SPEED_BINS_PX = (0.0, 0.7, 1.1, 2.5, 4.5, np.inf)
CHANGE_BINS = (-np.inf, 0.5, 0.8, 1.25, np.inf)


def persistence(observed_px: np.ndarray, future_px: np.ndarray, horizon: int) -> float:
    """The least-squares factor of the forecast displacement that comes true (NaN if none)."""
    last = observed_px[:, -1]
    forecast = KalmanCV().predict(observed_px).point_px()[:, horizon - 1] - last
    true = future_px[:, horizon - 1] - last
    energy = float((forecast ** 2).sum())
    return float((true * forecast).sum() / energy) if energy > 0 else float('nan')


def report(path: str, horizon: int) -> None:
    tracks, description = load_tracks(path)
    windows = cut_windows(tracks)
    clean = windows.clean
    observed, future = windows.observed_px[clean], windows.future_px[clean]
    print(f'{description}: {int(clean.sum())} clean windows of {len(clean)}')
    print(f'  a (all clean windows) = {persistence(observed, future, horizon):.3f}')
    step = np.median(np.linalg.norm(np.diff(observed, axis=1), axis=2), axis=1)
    early = (observed[:, 3] - observed[:, 0]) / 3
    late = (observed[:, -1] - observed[:, -4]) / 3
    change = (late * early).sum(1) / np.maximum((early * early).sum(1), 1e-9)
    for name, values, bins in (('median step px/frame', step, SPEED_BINS_PX),
                               ('speed change (late / early)', change, CHANGE_BINS)):
        cells = []
        for low, high in itertools.pairwise(bins):
            inside = (values >= low) & (values < high)
            if inside.sum() >= 20:
                a = persistence(observed[inside], future[inside], horizon)
                cells.append(f'[{low:g}, {high:g}) n={int(inside.sum())} a={a:.2f}')
        print(f'  by {name}: ' + ' | '.join(cells))
    per_track = []
    for track in tracks:
        single = cut_windows([track])
        if single.clean.sum() >= 20:
            a = persistence(single.observed_px[single.clean], single.future_px[single.clean],
                            horizon)
            if np.isfinite(a):
                per_track.append(a)
    if per_track:
        q = np.quantile(per_track, [0.1, 0.25, 0.5, 0.75, 0.9])
        print(f'  per sequence ({len(per_track)}): a quantiles 10/25/50/75/90 % = '
              + ' / '.join(f'{v:.2f}' for v in q)
              + f'; share with a > 0.85: {np.mean(np.array(per_track) > 0.85):.2f}')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('data', nargs='+')
    parser.add_argument('--horizon', type=int, default=12)
    args = parser.parse_args()
    for path in args.data:
        report(path, args.horizon)


if __name__ == '__main__':
    main()
