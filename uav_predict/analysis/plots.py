"""The figures of the analysis subcommands (matplotlib; imported only when a figure is drawn).

Every figure is written atomically as a PNG; an unwritable path raises
:class:`uav_common.output_checks.OutputError`. Image-space axes follow the image frame (u right, v
down), so v is drawn downwards as on screen.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from uav_common.files import atomic_path
from uav_predict.analysis.persistence import DIRECTIONS, OFFSET_BINS, PersistenceReport
from uav_predict.analysis.prototypes import Aligned, Prototypes
from uav_predict.analysis.trajectory_stats import (
    LABELS,
    LOG_SCALE,
    UNITS,
    Divergence,
    StatisticsConfig,
    TrajectoryStatistics,
    shared_bins,
)

if TYPE_CHECKING:
    from uav_predict.analysis.bridging import BridgingReport
    from uav_predict.analysis.diversity import TrackSet

MAX_DRAWN_TRACKS = 300
MAX_DRAWN_ALIGNED = 1500
MAX_DRAWN_MEMBERS = 150


def _save(figure: Figure, path: Path) -> None:
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format='png', dpi=110)


def _aligned_limits(aligned: Sequence[np.ndarray], prototypes: Prototypes) -> tuple[
        tuple[float, float], tuple[float, float]]:
    """Axis limits covering the bulk (1st..99th percentile) of aligned points and prototypes."""
    parts = [a.reshape(-1, 2) for a in aligned if len(a)] + [prototypes.points.reshape(-1, 2)]
    points = np.concatenate(parts)
    low = np.minimum(np.percentile(points, 1, axis=0), prototypes.points.reshape(-1, 2).min(0))
    high = np.maximum(np.percentile(points, 99, axis=0), prototypes.points.reshape(-1, 2).max(0))
    span = float(max(high[0] - low[0], high[1] - low[1], 1e-6))
    centre = (low + high) / 2.0
    half = 0.55 * span
    return ((centre[0] - half, centre[0] + half), (centre[1] - half, centre[1] + half))


def _lines(ax: Axes, tracks: Sequence[np.ndarray], **kwargs: Any) -> None:
    # One LineCollection instead of thousands of plot() calls keeps big inputs fast.
    if len(tracks):
        ax.add_collection(LineCollection([np.asarray(t) for t in tracks], **kwargs))


def _subsample(count: int, limit: int, rng: np.random.Generator) -> np.ndarray:
    return np.sort(rng.choice(count, limit, replace=False)) if count > limit else np.arange(count)


def _draw_prototype(ax: Axes, prototype: np.ndarray, members: np.ndarray, colour: str,
                    limits: tuple[tuple[float, float], tuple[float, float]]) -> None:
    _lines(ax, list(members), colors='0.6', linewidths=0.4, alpha=0.35)
    ax.plot(prototype[:, 0], prototype[:, 1], '-o', color=colour, lw=2.0, ms=2.5)
    ax.plot(prototype[:1, 0], prototype[:1, 1], 'ks', ms=4)
    ax.set_xlim(*limits[0])
    ax.set_ylim(limits[1][1], limits[1][0])  # aligned y follows image v: down, as on screen
    ax.set_aspect('equal')
    ax.set_xticks([])
    ax.set_yticks([])


def plot_diversity(path: Path, track_set: TrackSet, aligned: Aligned, prototypes: Prototypes,
                   assignment: np.ndarray, rng: np.random.Generator) -> None:
    """The paper's layout: data | aligned data | prototype 1 .. K (share in each title)."""
    k = prototypes.count
    figure = Figure(figsize=(2.1 * (k + 2), 2.9), layout='constrained')
    axes = figure.subplots(1, k + 2)
    shares = prototypes.shares(assignment)
    labels = prototypes.labels()

    data_ax = axes[0]
    drawn = _subsample(len(track_set.tracks), MAX_DRAWN_TRACKS, rng)
    _lines(data_ax, [track_set.tracks[i] for i in drawn], linewidths=0.6,
           colors=[f'C{i % 10}' for i in range(len(drawn))])
    if len(track_set.image_sizes_px) == 1:
        width, height = track_set.image_sizes_px[0]
        data_ax.set_xlim(0, width)
        data_ax.set_ylim(height, 0)
    else:
        data_ax.autoscale()
        data_ax.invert_yaxis()
    data_ax.set_aspect('equal')
    data_ax.set_title(f'Data\n{len(track_set.tracks)} tracks ({len(drawn)} drawn)', fontsize=9)
    data_ax.set_xlabel('u / px', fontsize=8)
    data_ax.set_ylabel('v / px', fontsize=8)
    data_ax.tick_params(labelsize=6)

    limits = _aligned_limits([aligned.points], prototypes)
    aligned_ax = axes[1]
    shown = _subsample(len(aligned), MAX_DRAWN_ALIGNED, rng)
    _lines(aligned_ax, list(aligned.points[shown]), colors='C0', linewidths=0.3, alpha=0.25)
    aligned_ax.set_xlim(*limits[0])
    aligned_ax.set_ylim(limits[1][1], limits[1][0])
    aligned_ax.set_aspect('equal')
    aligned_ax.set_title(f'Aligned data\n{len(aligned)} samples', fontsize=9)
    aligned_ax.tick_params(labelsize=6)

    for j in range(k):
        ax = axes[j + 2]
        members = np.flatnonzero(assignment == j)
        members = members[_subsample(len(members), MAX_DRAWN_MEMBERS, rng)]
        _draw_prototype(ax, prototypes.points[j], aligned.points[members], 'C3', limits)
        ax.set_title(f'P{j + 1}: {labels[j]}\n{shares[j]:.1%} of samples', fontsize=9)
    figure.suptitle(f'{track_set.name} ({track_set.kind}): {len(track_set.tracks)} tracks, '
                    f'{len(aligned)} sub-sequences of {prototypes.points.shape[1]} frames; '
                    'prototypes', fontsize=10)
    _save(figure, path)


def plot_share_comparison(path: Path, sets: Sequence[TrackSet], analyses: Sequence[Aligned],
                          assignments: Sequence[np.ndarray], prototypes: Prototypes,
                          fit_on: str, rng: np.random.Generator) -> None:
    """Shared prototypes (top row) and each input's share per prototype (bar plot)."""
    k = prototypes.count
    figure = Figure(figsize=(max(2.0 * k, 8.0), 5.6), layout='constrained')
    grid = figure.add_gridspec(2, k, height_ratios=(1.0, 1.1))
    limits = _aligned_limits([a.points for a in analyses], prototypes)
    labels = prototypes.labels()
    shares = np.array([prototypes.shares(a) for a in assignments])  # [I, K]
    for j in range(k):
        ax = figure.add_subplot(grid[0, j])
        members = [a.points[asg == j] for a, asg in zip(analyses, assignments, strict=True)]
        pooled = np.concatenate(members)  # one entry per input, never empty
        pooled = pooled[_subsample(len(pooled), MAX_DRAWN_MEMBERS, rng)]
        _draw_prototype(ax, prototypes.points[j], pooled, 'C3', limits)
        per_input = ' / '.join(f'{s:.0%}' for s in shares[:, j])
        ax.set_title(f'P{j + 1}: {labels[j]}\n{per_input}', fontsize=8)
    bars = figure.add_subplot(grid[1, :])
    width = 0.8 / len(sets)
    x = np.arange(k)
    for i, track_set in enumerate(sets):
        bars.bar(x + (i - (len(sets) - 1) / 2) * width, shares[i] * 100.0, width,
                 label=f'{track_set.name} ({track_set.kind}, {len(assignments[i])} samples)',
                 color=f'C{i}')
    bars.set_xticks(x, [f'P{j + 1}\n{labels[j]}' for j in range(k)], fontsize=8)
    bars.set_ylabel('share of samples / %')
    bars.legend(fontsize=8)
    bars.grid(axis='y', alpha=0.3)
    names = ' / '.join(s.name for s in sets)
    figure.suptitle(f'Prototypes fitted on {fit_on}; shares {names}', fontsize=10)
    _save(figure, path)


def plot_quantity(path: Path, quantity: str, sets: Sequence[TrackSet],
                  statistics: Sequence[TrajectoryStatistics], divergences: Sequence[Divergence],
                  config: StatisticsConfig) -> None:
    """Histograms on shared bins (left) and empirical CDFs (right) of one quantity."""
    values = [s.values(quantity) for s in statistics]
    present = [v for v in values if v.size]
    if not present:
        return
    log = LOG_SCALE[quantity]
    floor = config.log_floor(quantity)
    edges = shared_bins(present, bins=config.bins, log=log, floor=floor)
    # Fixed margins: constrained layout would draw the log-scale ticks twice per save.
    figure = Figure(figsize=(10.0, 3.8))
    figure.subplots_adjust(left=0.07, right=0.98, bottom=0.14, top=0.85, wspace=0.22)
    hist_ax, cdf_ax = figure.subplots(1, 2)
    for i, (track_set, v) in enumerate(zip(sets, values, strict=True)):
        if not v.size:
            continue
        counts, _ = np.histogram(v, bins=edges)
        probability = counts / counts.sum()
        label = f'{track_set.name}: n={v.size}, median {np.median(v):.3g}'
        below = float(np.mean(v < floor))
        if log and below > 0:
            label += f', {below:.1%} < {floor:g}'
        if log:
            hist_ax.stairs(probability[1:], edges[1:], color=f'C{i}', lw=1.5, label=label)
        else:
            hist_ax.stairs(probability, edges, color=f'C{i}', lw=1.5, label=label)
        ordered = np.sort(v)
        cdf_ax.step(np.maximum(ordered, floor) if log else ordered,
                    np.arange(1, v.size + 1) / v.size, where='post', color=f'C{i}')
    unit = UNITS[quantity]
    for ax in (hist_ax, cdf_ax):
        ax.set_xlabel(f'{LABELS[quantity]} / {unit}')
        if log:
            ax.set_xscale('log')
        ax.grid(alpha=0.3)
    hist_ax.set_ylabel('probability per bin')
    cdf_ax.legend(*hist_ax.get_legend_handles_labels(), fontsize=7, loc='best')
    cdf_ax.set_ylabel('empirical CDF')
    if log and any(np.any(v < floor) for v in present):
        hist_ax.set_title(f'values < {floor:g} not drawn (log axis)', fontsize=8)
        cdf_ax.set_title(f'values < {floor:g} drawn at {floor:g}', fontsize=8)
    text = '; '.join(f'{sets[0].name} vs {sets[i + 1].name}: JS {d.js_divergence_bits:.3f} bit, '
                     f'W {d.wasserstein:.3g} {unit}' for i, d in enumerate(divergences))
    figure.suptitle(f'{LABELS[quantity]}: {text}', fontsize=9)
    _save(figure, path)


def plot_persistence(results: Sequence[PersistenceReport], path: str | Path) -> None:
    """Per-sequence ``a`` (cumulative share) and ``a`` by image position, one colour per set."""
    # Figure, not pyplot: no global figure registry and no backend to choose
    figure = Figure(figsize=(15, 5), layout='constrained')
    left, right = figure.subplots(1, 2, gridspec_kw={'width_ratios': [1, 1.5]})
    cells = [(b, name) for b in range(len(OFFSET_BINS) - 1) for name in DIRECTIONS]
    width = 0.8 / max(len(results), 1)
    for k, result in enumerate(results):
        label = result.name
        values = np.sort(np.asarray(result.per_track, float))
        if values.size:
            left.step(values, np.arange(1, values.size + 1) / values.size, where='post',
                      marker='o' if values.size < 5 else None,
                      label=f'{label} ({values.size})')
        heights = [result.positions.get(c, (0, np.nan))[1] for c in cells]
        right.bar(np.arange(len(cells)) + (k - (len(results) - 1) / 2) * width, heights,
                  width, label=label)
    left.axvline(1.0, color='grey', linestyle=':')
    left.set_xlim(-0.5, 1.5)
    left.set_xlabel('a of a sequence (1 = constant velocity holds, 0 = the target stops)')
    left.set_ylabel('share of sequences with at most this a')
    left.set_title('Motion persistence per sequence (clean windows)')
    if left.get_legend_handles_labels()[0]:  # no sequence with 20 clean windows: no curve
        left.legend(fontsize=8)
    left.grid(alpha=0.3)
    edges = [f'{low:g}-{high:g} W' if np.isfinite(high) else f'> {low:g} W'
             for low, high in itertools.pairwise(OFFSET_BINS)]
    right.set_xticks(np.arange(len(cells)), [f'{name}\n{edges[b]}' for b, name in cells],
                     fontsize=8)
    right.axhline(1.0, color='grey', linestyle=':')
    right.set_ylabel('a')
    right.set_title('By distance from the image centre (image widths W) and the motion '
                    'relative to it')
    right.legend(fontsize=8)
    right.grid(alpha=0.3, axis='y')
    _save(figure, Path(path))


#: The colour of each row of a bridging report's figure (the held last detection: gray).
BRIDGING_COLOURS = {'rnn_mdn': 'tab:red', 'kalman_cv': 'tab:blue'}


def draw_search_errors(ax: Axes, report: BridgingReport,
                       labels: dict[str, str] | None = None) -> None:
    """The mean search error by frames since the last detection, a line per predictor and
    the last detection held (``labels``: display names), the scored frames under the
    ticks."""
    table = report.table()
    since = np.arange(1, report.largest + 1)
    for name in report.runs[0].error_px:
        ax.plot(since, table[f'{name} mean px'], 'o-',
                color=BRIDGING_COLOURS.get(name, 'gray'),
                label=(labels or {}).get(name, name))
    ax.set_xticks(since, [f'{s}\n({n})' for s, n in zip(since, table['frames'], strict=True)])
    ax.set_xlabel(f'frames since the last detection (scored frames, {len(report.runs)} '
                  'draws)')
    ax.set_ylabel('search point to truth, mean px')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)


def plot_bridging(report: BridgingReport, path: str | Path) -> None:
    """The search error and the share of truths in the 95 % region by frames since the last
    detection (:class:`~uav_predict.analysis.bridging.BridgingReport`)."""
    figure = Figure(figsize=(10.0, 4.2), dpi=110)
    error_ax, region_ax = figure.subplots(1, 2)
    draw_search_errors(error_ax, report)
    table = report.table()
    since = np.arange(1, report.largest + 1)
    for name in report.runs[0].inside:
        region_ax.plot(since, table[f'{name} in 95 %'], 'o-',
                       color=BRIDGING_COLOURS.get(name, 'gray'), label=name)
    region_ax.axhline(0.9545, color='black', lw=1.0, ls='--', label='nominal')
    region_ax.set_xlabel('frames since the last detection')
    region_ax.set_ylabel("share of truths in the first step's 95 % region")
    region_ax.grid(alpha=0.3)
    region_ax.legend(fontsize=8)
    figure.suptitle(report.lines()[0], fontsize=9)
    figure.tight_layout()
    _save(figure, Path(path))
