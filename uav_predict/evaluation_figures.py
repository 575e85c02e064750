"""Human-readable evaluation output: the metrics table as markdown, example-prediction PNGs
and the calibration curves.

The markdown follows the paper's table (FDE and sigma_FDE at 8/8, 8/10 and 8/12 frames, one row
per approach), once per subset, followed by the metrics the paper lacks (median FDE, ADE, NLL
and 1-/2-sigma coverage).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from uav_common.files import atomic_path
from uav_predict.classical_bar import best_classical_markdown
from uav_predict.data.windows import Windows
from uav_predict.metrics import (
    COVERAGE_PROBABILITIES,
    CalibrationRow,
    MetricRow,
    hdr_log_density_thresholds,
    mixture_log_prob,
)
from uav_predict.predictors.base import Prediction

DISPLAY_NAMES = {
    'rnn_mdn': 'RNN-MDN',
    'kalman_cv': 'Kalman filter (CV)',
    'kalman_cv_tuned': 'Kalman filter (CV), process noise tuned in hindsight (oracle)',
    'linear': 'Linear (least squares)',
    'linear_last2': 'Linear (last two points)',
    'last_point': 'Last point',
}
SUBSET_TITLES = {'all': 'All windows', 'clean': 'Clean windows'}


def _display(model: str) -> str:
    return DISPLAY_NAMES.get(model, model)


def metrics_markdown(rows: Sequence[MetricRow], *, title: str = 'Evaluation',
                     notes: Sequence[str] = ()) -> str:
    """The metrics as markdown: the paper's FDE table and an extended table per subset, then
    the best classical predictor per subset and horizon
    (:func:`uav_predict.classical_bar.best_classical_markdown`).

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
    counts = {r.subset: r.windows for r in rows}
    all_clean = 'clean' in counts and counts.get('all') == counts['clean']
    for subset in dict.fromkeys(r.subset for r in rows):
        if all_clean and subset == 'clean':
            continue  # the same windows as 'all': the same table
        by_key = {(r.model, r.horizon): r for r in rows if r.subset == subset}
        count = counts[subset]
        note = '; every window is clean' if all_clean and subset == 'all' else ''
        lines += [f'## {SUBSET_TITLES.get(subset, subset)} ({count} windows{note})', '']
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
    lines += best_classical_markdown(rows)
    return '\n'.join(lines)


HDR_GRID = 240
"""Grid points per axis of the view on which the highest-density regions are traced."""
#: Smallest margin around the drawn track, pixels, and the share of its extent added.
VIEW_MARGIN_PX = 12.0
VIEW_MARGIN_SHARE = 0.25
#: The shorter side of the view is at least this share of the longer one.
VIEW_MIN_ASPECT = 0.75
#: Line style of each future step's region (by rank of the step: the first, the second, ...).
STEP_STYLES = ('dashed', 'solid', 'dotted', 'dashdot')
COLORS = ('tab:red', 'tab:blue', 'tab:orange', 'tab:purple', 'tab:brown', 'tab:gray',
          'tab:olive', 'tab:cyan')


def example_view(points_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` corners, pixels, of the view on ``[P, 2]`` points: their bounding box
    with a margin, widened so that neither side is much shorter than the other."""
    finite = points_px[np.isfinite(points_px).all(axis=1)]
    low, high = finite.min(axis=0), finite.max(axis=0)
    span = high - low
    margin = max(VIEW_MARGIN_PX, VIEW_MARGIN_SHARE * float(span.max()))
    side = np.maximum(span + 2 * margin, VIEW_MIN_ASPECT * float(span.max() + 2 * margin))
    centre = (low + high) / 2
    return centre - side / 2, centre + side / 2


def hdr_region(axes: Axes, low: np.ndarray, high: np.ndarray, mean_px: np.ndarray,
               cov_px2: np.ndarray, weight: np.ndarray, probability: float, color: str,
               linestyle: str) -> str:
    """Trace the highest-density region of probability ``probability`` of one 2-D mixture
    (``[K, 2]`` means, ``[K, 2, 2]`` covariances, ``[K]`` weights) inside the view ``low`` ..
    ``high``. Returns ``'inside'``, ``'beyond'`` (it reaches past the view) or ``'covers'`` (it
    holds the whole view, so no line is drawn)."""
    threshold = hdr_log_density_thresholds(mean_px[None], cov_px2[None], weight[None],
                                           (probability,))[0, 0]
    u = np.linspace(low[0], high[0], HDR_GRID)
    v = np.linspace(low[1], high[1], HDR_GRID)
    grid = np.stack(np.meshgrid(u, v), axis=-1).reshape(-1, 2)  # [G, 2]
    count = grid.shape[0]
    log_density = mixture_log_prob(np.broadcast_to(mean_px, (count, *mean_px.shape)),
                                   np.broadcast_to(cov_px2, (count, *cov_px2.shape)),
                                   np.broadcast_to(weight, (count, *weight.shape)),
                                   grid).reshape(HDR_GRID, HDR_GRID)
    inside = log_density >= threshold
    if inside.any() and not inside.all():
        axes.contour(u, v, log_density, levels=[threshold], colors=[color], linewidths=1.0,
                     linestyles=linestyle, alpha=0.8)
    border = np.concatenate([inside[0], inside[-1], inside[:, 0], inside[:, -1]])
    return 'covers' if inside.all() else 'beyond' if border.any() else 'inside'


def _border_in_view(low: np.ndarray, high: np.ndarray, width: float, height: float) -> bool:
    """True if an edge of the ``width`` x ``height`` image crosses the view ``low`` .. ``high``."""
    spans_u = low[0] < width and high[0] > 0
    spans_v = low[1] < height and high[1] > 0
    crosses_u = any(low[0] <= edge <= high[0] for edge in (0.0, width))
    crosses_v = any(low[1] <= edge <= high[1] for edge in (0.0, height))
    return bool((crosses_u and spans_v) or (crosses_v and spans_u))


def extent_note(extents: Mapping[int, str] | Mapping[str, str]) -> str:
    """The legend's note on the regions that are not wholly in view (``where -> extent``, as
    :func:`hdr_region` returns it; ``where``: a step, or the frame in words)."""
    parts = []
    for extent, text in (('beyond', 'reaches past the view'), ('covers', 'holds the view')):
        steps = [str(step) for step, e in extents.items() if e == extent]
        if steps:
            parts.append(f'{" and ".join(steps)} {text}')
    return f' (region at {"; ".join(parts)})' if parts else ''


def plot_example(path: str | Path, windows: Windows, index: int,
                 predictions: Mapping[str, Prediction], **options: object) -> Path:
    """:func:`example_figure` written to the PNG ``path`` (atomically)."""
    figure = example_figure(windows, index, predictions, **options)  # type: ignore[arg-type]
    path = Path(path)
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format='png', bbox_inches='tight')  # the legend is outside
    return path


def _draw_track(axes: Axes, observed: np.ndarray, future: np.ndarray,
                region_steps: Sequence[int]) -> None:
    """The observed track, the truth after it, and the truth at each of ``region_steps``."""
    axes.plot(observed[:, 0], observed[:, 1], 'o-', color='black', ms=3.5, lw=1.2,
              label='observed', zorder=4)
    truth = np.vstack([observed[-1:], future])
    axes.plot(truth[:, 0], truth[:, 1], 'o-', color='tab:green', ms=3.5, lw=1.2,
              label='ground truth', zorder=4)
    marked = [step for step in region_steps if step <= future.shape[0]]
    if marked:
        axes.plot(future[np.array(marked) - 1, 0], future[np.array(marked) - 1, 1], 's',
                  mfc='none', mec='tab:green', ms=9, zorder=4,
                  label='truth at step ' + ', '.join(map(str, marked)))


def example_figure(windows: Windows, index: int, predictions: Mapping[str, Prediction],
                   region_steps: Sequence[int] = (8, 12),
                   probability: float = COVERAGE_PROBABILITIES[0]) -> Figure:
    """Draw one window: the observed track, the truth, each model's mean forecast and its
    highest-density region of ``probability`` at the future steps ``region_steps`` (1-based).

    The view is zoomed on the track, the truth and the forecast means (with a margin), drawn
    like the image (v down), with the image border where it is in view. Regions are traced
    exactly inside the view (a mixture's moment-matched ellipse is much larger than where its
    mass is); the legend, outside the axes, says which regions reach beyond the view.

    Args:
        windows: The evaluated windows.
        index: Which window to draw.
        predictions: Model name -> predictions for all windows.
        region_steps: Future steps that get their region.
        probability: Probability mass of the drawn regions (default 1σ, 68.27 %: the 2σ
            region of a mixture with a wide low-weight component often holds the whole
            view).
    """
    observed = windows.observed_px[index]  # [O, 2] px
    future = windows.future_px[index]  # [N, 2] px
    means = {model: prediction.point_px()[index] for model, prediction in predictions.items()}
    low, high = example_view(np.vstack([observed, future, *means.values()]))
    figure = Figure(figsize=(8.6, 5.4), dpi=110)
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    width, height = (float(x) for x in windows.image_size_px[index])
    if width > 0 and height > 0 and _border_in_view(low, high, width, height):
        axes.add_patch(Rectangle((0.0, 0.0), width, height, fill=False, color='black',
                                 lw=1.5, label=f'image border ({width:g} x {height:g} px)'))
    _draw_track(axes, observed, future, region_steps)
    for color, (model, prediction) in zip(COLORS, predictions.items(), strict=False):
        mean = means[model]  # [N, 2] px
        extents = {}
        for k, step in enumerate(region_steps):
            if step <= mean.shape[0]:
                extents[step] = hdr_region(axes, low, high,
                                           prediction.mean_px[index, step - 1],
                                           prediction.cov_px2[index, step - 1],
                                           prediction.weight[index, step - 1], probability,
                                           color, STEP_STYLES[k % len(STEP_STYLES)])
        path_px = np.vstack([observed[-1:], mean])
        axes.plot(path_px[:, 0], path_px[:, 1], '.--', color=color, ms=3, lw=1.0, zorder=3,
                  label=_display(model) + extent_note(extents))
    axes.set_xlim(low[0], high[0])
    axes.set_ylim(high[1], low[1])  # v down, as in the image
    axes.set_aspect('equal', adjustable='box')
    axes.set_xlabel('u / px')
    axes.set_ylabel('v / px')
    subset = 'clean' if windows.clean[index] else 'not clean'
    styles = ', '.join(f'step {s} {STEP_STYLES[k % len(STEP_STYLES)]}'
                       for k, s in enumerate(region_steps))
    axes.set_title(f'{windows.sequence[index]}, frames {windows.start_frame[index]}+ '
                   f'({subset})\n{100 * probability:.1f} % highest-density regions: {styles}',
                   fontsize=9)
    axes.legend(fontsize=8, loc='upper left', bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    axes.grid(alpha=0.3)
    return figure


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
    for k, subset in enumerate(subsets):
        axes = figure.add_subplot(1, len(subsets), k + 1)
        axes.plot([0, 1], [0, 1], color='grey', linestyle=':', label='calibrated')
        mine = [r for r in rows if r.subset == subset and r.horizon == horizon]
        models = list(dict.fromkeys(r.model for r in mine))
        for color, model in zip(COLORS, models, strict=False):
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
