"""How much of the constant-velocity forecast comes true: the motion persistence of a data set.

Usage: uav-predict persistence DATA [DATA ...] [--horizon 12] [--plot OUT.png]

DATA is an Anti-UAV annotation file or folder, or a uav_synth dataset folder. On the clean
windows of the evaluation protocol (8 observed + 12 future frames, stride 5), the Kalman
filter's forecast displacement ``d`` (last observed point to forecast at ``--horizon``) is
compared with the true displacement ``t``; the least-squares factor ``a = sum(t . d) /
sum(d . d)`` says how much of the extrapolated motion continues (1: constant velocity holds;
0: the target stops, as when a camera re-centres it). Printed: ``a`` over all clean windows,
per speed bin (median observed step) and per observed speed change (last three steps over the
first three), by where the target is in the image (distance of the last observed point from
the image centre in image widths, and whether the forecast moves it towards the centre, across
or away: a camera operator re-centres targets that drift away), and the quantiles of ``a`` per
sequence (sequences with at least 20 clean windows), and whether an observed speed change
continues (:func:`speed_change_slope`). ``--plot`` draws the per-sequence
distribution and the image-position breakdown of every DATA side by side
(:func:`uav_predict.analysis.plots.plot_persistence`). A diagnostic for
synthetic-vs-real comparisons; nothing it computes is used to train or choose a model.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from uav_predict.data.windows import WindowConfig, cut_windows
from uav_predict.errors import UavPredictError
from uav_predict.evaluation import load_tracks
from uav_predict.predictors.base import ImageFrames
from uav_predict.predictors.kalman import KalmanCV

SPEED_BINS_PX = (0.0, 0.7, 1.1, 2.5, 4.5, np.inf)
CHANGE_BINS = (-np.inf, 0.5, 0.8, 1.25, np.inf)
OFFSET_BINS = (0.0, 0.05, 0.15, np.inf)  # distance from the image centre, image widths
DIRECTIONS = ('towards', 'across', 'away')
FUTURE_FRAMES = WindowConfig().future  # of the evaluation protocol's windows


@dataclass(frozen=True)
class PersistenceReport:
    """The persistence figures of one data set.

    Attributes:
        name: Short name of the source (its folder, or ``folder/file``), for legends.
        lines: The printed report, one string per line.
        per_track: ``a`` of every sequence with at least 20 clean windows.
        positions: ``{(offset bin, direction): (windows, a)}`` (:func:`by_position`).
    """

    name: str
    lines: list[str]
    per_track: list[float]
    positions: dict[tuple[int, str], tuple[int, float]]


def persistence(observed_px: np.ndarray, future_px: np.ndarray, horizon: int) -> float:
    """The least-squares factor of the forecast displacement that comes true (NaN if none)."""
    last = observed_px[:, -1]
    forecast = KalmanCV().predict(observed_px).point_px()[:, horizon - 1] - last
    true = future_px[:, horizon - 1] - last
    energy = float((forecast ** 2).sum())
    return float((true * forecast).sum() / energy) if energy > 0 else float('nan')


def speed_change_slope(observed_px: np.ndarray, future_px: np.ndarray, change: np.ndarray,
                       horizon: int) -> tuple[float, float, int, float] | None:
    """Does an observed speed change continue? ``(intercept, slope, windows, correlation)``
    of the least-squares line ``share = intercept + slope (change - 1)``, or None with fewer
    than 20 windows or no speed change among them.

    ``share`` is one window's true displacement along the forecast as a fraction of the
    forecast (``t . d / d . d``, clipped to [-1, 3] so that a label jump does not dominate);
    ``change`` the observed speed change (late / early, as in the bins). Windows with a
    forecast of more than 3 px and a moderate change (0.5-1.5) count. A slope near 1.2-1.7
    is what constant acceleration gives (the speed keeps changing at the same rate), 0 says
    an observed speed change tells nothing about the future, a negative slope that the speed
    oscillates (what sped up slows down again).
    """
    last = observed_px[:, -1]
    forecast = KalmanCV().predict(observed_px).point_px()[:, horizon - 1] - last
    energy = (forecast ** 2).sum(1)
    share = ((future_px[:, horizon - 1] - last) * forecast).sum(1) / np.maximum(energy, 1e-9)
    used = (energy > 9.0) & (change > 0.5) & (change < 1.5)
    x, y = change[used] - 1.0, np.clip(share[used], -1.0, 3.0)
    if used.sum() < 20 or x.std() < 1e-9:  # too few windows, or no speed change to regress on
        return None
    slope, intercept = np.polyfit(x, y, 1)
    correlation = float(np.corrcoef(x, y)[0, 1]) if y.std() > 0 else 0.0
    return float(intercept), float(slope), int(used.sum()), correlation


def direction_of(observed_px: np.ndarray, frames: ImageFrames, horizon: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """``[W]`` distance of the last point from the image centre (image widths) and ``[W]``
    index into :data:`DIRECTIONS` of the forecast's motion relative to the centre."""
    last = observed_px[:, -1]
    forecast = KalmanCV().predict(observed_px).point_px()[:, horizon - 1] - last
    offset = frames.position_features(observed_px)[:, -1]  # [W, 2] image widths
    distance = np.linalg.norm(offset, axis=1)
    cosine = (forecast * offset).sum(1) / np.maximum(
        np.linalg.norm(forecast, axis=1) * distance, 1e-12)
    return distance, np.digitize(cosine, (-0.5, 0.5))  # < -0.5 towards, > 0.5 away


def by_position(observed: np.ndarray, future: np.ndarray, frames: ImageFrames,
                horizon: int) -> dict[tuple[int, str], tuple[int, float]]:
    """``{(offset bin, direction): (windows, a)}`` for cells with at least 20 windows."""
    distance, direction = direction_of(observed, frames, horizon)
    cells = {}
    for b, (low, high) in enumerate(itertools.pairwise(OFFSET_BINS)):
        for d, name in enumerate(DIRECTIONS):
            inside = (distance >= low) & (distance < high) & (direction == d)
            if inside.sum() >= 20:
                cells[b, name] = (int(inside.sum()),
                                  persistence(observed[inside], future[inside], horizon))
    return cells


def _binned(observed: np.ndarray, future: np.ndarray, horizon: int, values: np.ndarray,
            bins: Sequence[float]) -> str:
    """The persistence of the windows in each bin of ``values`` (20 windows or more)."""
    cells = []
    for low, high in itertools.pairwise(bins):
        inside = (values >= low) & (values < high)
        if inside.sum() >= 20:
            a = persistence(observed[inside], future[inside], horizon)
            cells.append(f'[{low:g}, {high:g}) n={int(inside.sum())} a={a:.2f}')
    return ' | '.join(cells)


def _per_track(tracks: Sequence[Any], horizon: int) -> list[float]:
    """The persistence of each track with 20 clean windows or more (finite ones only)."""
    per_track: list[float] = []
    for track in tracks:
        single = cut_windows([track])
        if single.clean.sum() >= 20:
            a = persistence(single.observed_px[single.clean], single.future_px[single.clean],
                            horizon)
            if np.isfinite(a):
                per_track.append(a)
    return per_track


def persistence_report(path: str | Path, horizon: int) -> PersistenceReport:
    """The persistence figures of one data set (see the module docstring).

    Args:
        path: An Anti-UAV annotation file or folder, or a uav_synth dataset folder.
        horizon: Future frame the forecast is compared at (1 ... 12).

    Raises:
        UavPredictError: For a horizon outside the windows' future.
        AnnotationError / DatasetFormatError: For missing or malformed data.
    """
    if not 1 <= horizon <= FUTURE_FRAMES:
        msg = f'--horizon must be 1 ... {FUTURE_FRAMES} (future frames per window), got {horizon}'
        raise UavPredictError(msg)
    tracks, description = load_tracks(path)
    windows = cut_windows(tracks)
    clean = windows.clean
    observed, future = windows.observed_px[clean], windows.future_px[clean]
    lines = [f'{description}: {int(clean.sum())} clean windows of {len(clean)}']
    lines.append(f'  a (all clean windows) = {persistence(observed, future, horizon):.3f}')
    step = np.median(np.linalg.norm(np.diff(observed, axis=1), axis=2), axis=1)
    early = (observed[:, 3] - observed[:, 0]) / 3
    late = (observed[:, -1] - observed[:, -4]) / 3
    change = (late * early).sum(1) / np.maximum((early * early).sum(1), 1e-9)
    for name, values, bins in (('median step px/frame', step, SPEED_BINS_PX),
                               ('speed change (late / early)', change, CHANGE_BINS)):
        lines.append(f'  by {name}: ' + _binned(observed, future, horizon, values, bins))
    trend = speed_change_slope(observed, future, change, horizon)
    if trend is not None:
        lines.append(f'  speed-change slope: share = {trend[0]:.2f} + {trend[1]:.2f} '
                     f'(change - 1) over {trend[2]} windows (corr {trend[3]:.2f})')
    frames = windows.frames()
    positions: dict[tuple[int, str], tuple[int, float]] = {}
    if frames is not None:
        positions = by_position(observed, future, frames.select(clean), horizon)
        for b, (low, high) in enumerate(itertools.pairwise(OFFSET_BINS)):
            row = [f'{name} n={positions[b, name][0]} a={positions[b, name][1]:.2f}'
                   for name in DIRECTIONS if (b, name) in positions]
            if row:
                lines.append(f'  by offset from the image centre [{low:g}, {high:g}) widths, '
                             'moving: ' + ' | '.join(row))
    per_track = _per_track(tracks, horizon)
    if per_track:
        q = np.quantile(per_track, [0.1, 0.25, 0.5, 0.75, 0.9])
        lines.append(f'  per sequence ({len(per_track)}): a quantiles 10/25/50/75/90 % = '
                     + ' / '.join(f'{v:.2f}' for v in q)
                     + f'; share with a > 0.85: {np.mean(np.array(per_track) > 0.85):.2f}')
    source = Path(path)
    name = f'{source.parent.name}/{source.name}' if source.is_file() else source.name
    return PersistenceReport(name, lines, per_track, positions)
