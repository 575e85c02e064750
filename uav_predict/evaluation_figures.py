"""Human-readable evaluation output: the metrics table as markdown, example-prediction PNGs
and the calibration curves.

The markdown follows the paper's table (FDE and sigma_FDE at 8/8, 8/10 and 8/12 frames, one row
per approach), once per subset, followed by the metrics the paper lacks (median FDE, ADE, NLL
and 1-/2-sigma coverage).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse

from uav_common.files import atomic_path
from uav_predict.data.windows import Windows
from uav_predict.metrics import (
    D2_1SIGMA,
    D2_2SIGMA,
    CalibrationRow,
    MetricRow,
    hdr_log_density_thresholds,
    mixture_log_prob,
)
from uav_predict.predictors.base import Prediction

DISPLAY_NAMES = {
    'rnn_mdn': 'RNN-MDN',
    'kalman_cv': 'Kalman filter (CV)',
    'linear': 'Linear (least squares)',
    'linear_last2': 'Linear (last two points)',
    'last_point': 'Last point',
}
SUBSET_TITLES = {'all': 'All windows', 'clean': 'Clean windows'}


def _display(model: str) -> str:
    return DISPLAY_NAMES.get(model, model)


def metrics_markdown(rows: Sequence[MetricRow], *, title: str = 'Evaluation',
                     notes: Sequence[str] = ()) -> str:
    """The metrics as markdown: the paper's FDE table and an extended table per subset.

    Args:
        rows: Rows from :func:`uav_predict.metrics.score_predictions`.
        title: First heading.
        notes: Lines printed under the heading (data source, window counts, skipped models).
    """
    lines = [f'# {title}', '']
    lines.extend(f'- {note}' for note in notes)
    if notes:
        lines.append('')
    models = list(dict.fromkeys(r.model for r in rows))
    horizons = sorted({r.horizon for r in rows})
    for subset in dict.fromkeys(r.subset for r in rows):
        by_key = {(r.model, r.horizon): r for r in rows if r.subset == subset}
        count = next(r.windows for r in rows if r.subset == subset)
        lines += [f'## {SUBSET_TITLES.get(subset, subset)} ({count} windows)', '']
        header = ['Approach'] + [f'{c} 8/{h}' for h in horizons for c in ('FDE/px', 'σ_FDE/px')]
        lines += ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
        for model in models:
            cells = [_display(model)]
            for h in horizons:
                row = by_key.get((model, h))
                cells += ([f'{row.fde_mean:.3f}', f'{row.fde_std:.3f}'] if row else ['', ''])
            lines.append('| ' + ' | '.join(cells) + ' |')
        lines.append('')
        header = ['Approach', 'horizon', 'FDE median/px', 'ADE/px', 'NLL/nats',
                  'coverage 1σ (68.3 %)', 'coverage 2σ (95.4 %)', 'HDR 1σ', 'HDR 2σ']
        lines += ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
        for model in models:
            for h in horizons:
                row = by_key.get((model, h))
                if row is None:
                    continue
                lines.append(f'| {_display(model)} | {h} | {row.fde_median:.3f} | '
                             f'{row.ade_mean:.3f} | {row.nll_mean:.3f} | '
                             f'{row.coverage_1sigma:.3f} | {row.coverage_2sigma:.3f} | '
                             f'{row.hdr_coverage_1sigma:.3f} | {row.hdr_coverage_2sigma:.3f} |')
        lines.append('')
    return '\n'.join(lines)


def _ellipse(mean_px: np.ndarray, cov_px2: np.ndarray, d2: float, **style: object) -> Ellipse:
    """The ``d^2`` Mahalanobis contour of a 2-D Gaussian as a matplotlib patch."""
    eigenvalues, eigenvectors = np.linalg.eigh(cov_px2)
    # eigh sorts ascending: the second eigenvector is the major axis, drawn as the width.
    minor, major = 2.0 * np.sqrt(d2 * np.maximum(eigenvalues, 0.0))
    angle = float(np.degrees(np.arctan2(eigenvectors[1, 1], eigenvectors[0, 1])))
    return Ellipse((float(mean_px[0]), float(mean_px[1])), float(major), float(minor),
                   angle=angle, fill=False, **style)


HDR_GRID = 200
"""Grid points per axis for the highest-density contours of a mixture."""


def _hdr_contours(axes: Axes, mean_px: np.ndarray, cov_px2: np.ndarray, weight: np.ndarray,
                  color: str) -> None:
    """Draw the 68.27 % / 95.45 % highest-density contours of one 2-D Gaussian mixture.

    Args:
        axes: Matplotlib axes.
        mean_px: ``[K, 2]`` component means.
        cov_px2: ``[K, 2, 2]`` component covariances.
        weight: ``[K]`` weights.
        color: Line colour.
    """
    thresholds = hdr_log_density_thresholds(mean_px[None], cov_px2[None], weight[None])[0]
    # A square grid around the mixture mean, 2.5 times the moment-matched 2-sigma radius: a
    # heavy-tailed mixture's 95 % region reaches past that ellipse, but not this far.
    mean = weight @ mean_px  # [2]
    spread = mean_px - mean
    total = np.einsum('k,kij->ij', weight, cov_px2) + np.einsum('k,ki,kj->ij', weight, spread,
                                                                  spread)
    reach = 2.5 * math.sqrt(D2_2SIGMA * float(np.linalg.eigvalsh(total)[-1]))
    low, high = mean - reach, mean + reach
    u = np.linspace(low[0], high[0], HDR_GRID)
    v = np.linspace(low[1], high[1], HDR_GRID)
    grid = np.stack(np.meshgrid(u, v), axis=-1).reshape(-1, 1, 2)  # [G, 1, 2]
    count = grid.shape[0]
    log_density = mixture_log_prob(np.broadcast_to(mean_px, (count, *mean_px.shape)),
                                   np.broadcast_to(cov_px2, (count, *cov_px2.shape)),
                                   np.broadcast_to(weight, (count, *weight.shape)),
                                   grid[:, 0]).reshape(HDR_GRID, HDR_GRID)
    # Ascending levels: the 95.45 % region has the lower density threshold. The view should
    # follow the contours, not the grid they were traced on.
    limits = axes.dataLim.frozen()
    contours = axes.contour(u, v, log_density, levels=[thresholds[1], thresholds[0]],
                            colors=[color], linewidths=0.9, linestyles='solid', alpha=0.7)
    axes.dataLim.set(limits)
    segments = [segment for level in contours.allsegs for segment in level if len(segment)]
    if segments:
        axes.update_datalim(np.concatenate(segments))


def plot_example(path: str | Path, windows: Windows, index: int,
                 predictions: Mapping[str, Prediction],
                 ellipse_steps: Sequence[int] = (8, 12)) -> Path:
    """Draw one window: observed track, ground truth, each model's mean and 1/2-sigma regions.

    The image axes are drawn like the image (v down). At the given future steps (1-based), a
    single Gaussian gets its 1/2-sigma ellipses, and a mixture the contours of its 68.27 % /
    95.45 % highest-density regions (the moment-matched ellipse of a mixture with a wide
    low-weight component is much larger than where its mass is). Written atomically.

    Args:
        path: Output PNG.
        windows: The evaluated windows.
        index: Which window to draw.
        predictions: Model name -> predictions for all windows.
        ellipse_steps: Future steps that get ellipses.
    """
    observed = windows.observed_px[index]  # [O, 2] px
    future = windows.future_px[index]  # [N, 2] px
    figure = Figure(figsize=(7.0, 5.6), dpi=110)
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    axes.plot(observed[:, 0], observed[:, 1], 'o-', color='black', ms=3, lw=1.2,
              label='observed')
    truth = np.vstack([observed[-1:], future])
    axes.plot(truth[:, 0], truth[:, 1], 'o-', color='tab:green', ms=3, lw=1.2,
              label='ground truth')
    colors = ['tab:red', 'tab:blue', 'tab:orange', 'tab:purple', 'tab:brown', 'tab:gray']
    for color, (model, prediction) in zip(colors, predictions.items(), strict=False):
        mean = prediction.point_px()[index]  # [N, 2] px
        cov = prediction.moment_matched_cov_px2()[index]  # [N, 2, 2] px^2
        path_px = np.vstack([observed[-1:], mean])
        axes.plot(path_px[:, 0], path_px[:, 1], '.--', color=color, ms=3, lw=1.0,
                  label=_display(model))
        for step in ellipse_steps:
            if step > mean.shape[0]:
                continue
            if prediction.weight.shape[2] > 1:
                _hdr_contours(axes, prediction.mean_px[index, step - 1],
                              prediction.cov_px2[index, step - 1],
                              prediction.weight[index, step - 1], color)
                continue
            for d2, alpha in ((D2_1SIGMA, 0.9), (D2_2SIGMA, 0.45)):
                axes.add_patch(_ellipse(mean[step - 1], cov[step - 1], d2, color=color,
                                        alpha=alpha, lw=0.9))
    axes.set_aspect('equal', adjustable='datalim')
    axes.invert_yaxis()
    axes.set_xlabel('u / px')
    axes.set_ylabel('v / px')
    subset = 'clean' if windows.clean[index] else 'not clean'
    steps = '/'.join(str(s) for s in ellipse_steps)
    axes.set_title(f'{windows.sequence[index]}, frames {windows.start_frame[index]}+ '
                   f'({subset}); 1σ/2σ regions at steps {steps}', fontsize=9)
    axes.legend(fontsize=8, loc='best')
    axes.grid(alpha=0.3)
    figure.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format='png')
    return path


def plot_calibration(path: str | Path, rows: Sequence[CalibrationRow],
                     horizon: int | None = None) -> Path:
    """The calibration curves: HDR coverage against nominal level, one panel per subset.

    A calibrated model lies on the diagonal; below it, its regions are too small
    (over-confident), above it too large. Written atomically.

    Args:
        path: Output PNG.
        rows: From ``score_predictions(..., calibration=rows)``.
        horizon: The horizon drawn (default: the largest in ``rows``).
    """
    horizon = max(r.horizon for r in rows) if horizon is None else horizon
    subsets = list(dict.fromkeys(r.subset for r in rows))
    figure = Figure(figsize=(5.0 * len(subsets), 4.6), dpi=110)
    FigureCanvasAgg(figure)
    colors = ['tab:red', 'tab:blue', 'tab:orange', 'tab:purple', 'tab:brown', 'tab:gray']
    for k, subset in enumerate(subsets):
        axes = figure.add_subplot(1, len(subsets), k + 1)
        axes.plot([0, 1], [0, 1], color='grey', linestyle=':', label='calibrated')
        mine = [r for r in rows if r.subset == subset and r.horizon == horizon]
        models = list(dict.fromkeys(r.model for r in mine))
        for color, model in zip(colors, models, strict=False):
            points = sorted((r.level, r.coverage) for r in mine if r.model == model)
            axes.plot(*zip(*points, strict=True), 'o-', color=color, ms=3, lw=1.2,
                      label=_display(model))
        count = mine[0].windows if mine else 0
        axes.set_title(f'{SUBSET_TITLES.get(subset, subset)} ({count}), step {horizon}',
                       fontsize=10)
        axes.set_xlabel('nominal probability of the highest-density region')
        axes.set_ylabel('share of true points inside')
        axes.set_xlim(0, 1)
        axes.set_ylim(0, 1)
        axes.set_aspect('equal')
        axes.grid(alpha=0.3)
        axes.legend(fontsize=8, loc='upper left')
    figure.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format='png')
    return path
