"""The README's two pictures, from committed inputs only.

* ``docs/figures/forecast.png``: one window of the committed sample bag
  (``bags/anti_uav410_val_sample``) forecast by the committed default model, self-scored as the
  node runs it, beside the Kalman filter: the observed track, the truth and each forecast with
  its 68 % highest-density region at steps 8 and 12 (the evaluation's example picture).
* ``docs/figures/coasting.png``: bridging missed detections on the sample bag. Left, one run
  of hidden detections: where the default model (self-scored, as the node runs it) and the
  coasting Kalman filter say to search at each missed frame and at the frame that detects the
  target again (the first step of the forecast from the frame before), with its 68 % region.
  Right, over the bag with a fifth of its detections hidden in bursts of mean 3 frames (ten
  draws): the mean distance of that search point from the truth, by frames since the last
  detection, beside holding the last detection
  (:func:`uav_predict.analysis.bridging.search_errors`).
* ``docs/figures/robustness.png``: the FDE ratio of the self-scored model to the filter at 12
  frames on every validation set, all and clean windows, from ``docs/figures/robustness.csv``
  (written by ``scripts/robustness.py --summary``), with the paper's two figures marked.

    .venv/bin/python scripts/readme_figures.py [--window N]
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from uav_predict.online import Forecast

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ROOT / 'docs' / 'figures'
SAMPLE_BAG = ROOT / 'bags' / 'anti_uav410_val_sample'
#: The coasting picture: detections hidden in its example run, and the draws of its summary.
BURST_FRAMES = 4
SUMMARY_MISSES, SUMMARY_SEEDS, SUMMARY_LARGEST = '0.2:3', 10, 6
#: Becker et al.'s FDE ratio RNN-MDN / Kalman filter at 12 frames.
PAPER = {'IR (paper)': 0.90, 'EO (paper)': 0.68}


def forecast_figure(out: Path, window: int | None) -> int:
    """Draw one clean window of the sample bag; returns its index."""
    from uav_common.bag_reader import read_observation_bag
    from uav_predict.bag_replay import replayed_sequences
    from uav_predict.data.windows import cut_windows
    from uav_predict.evaluation import build_predictors, evaluate_predictors
    from uav_predict.evaluation_figures import plot_example

    sequences = replayed_sequences(read_observation_bag(SAMPLE_BAG, ''))
    windows = cut_windows(sequences)
    predictors, _ = build_predictors(['rnn_mdn', 'kalman_cv'], None, True)
    predictions: dict = {}
    evaluate_predictors(predictors, windows, tracks=sequences, predictions=predictions)
    if window is None:
        # the clean window where the model's lead over the filter at 12 frames is the median
        # one: typical, not the best case
        clean = np.flatnonzero(windows.clean)
        errors = {name: np.linalg.norm(p.point_px()[clean, -1] - windows.future_px[clean, -1],
                                       axis=-1) for name, p in predictions.items()}
        lead = errors['kalman_cv'] - errors['rnn_mdn']
        window = int(clean[np.argsort(lead)[len(lead) // 2]])
    plot_example(out, windows, window, predictions)
    return window


class _Burst:
    """Hides frames ``start .. start + BURST_FRAMES - 1`` of the track named ``name``."""

    def __init__(self, name: str, start: int) -> None:
        self.name, self.start = name, start

    def apply(self, name: str, track_px: np.ndarray) -> np.ndarray:
        track = np.array(track_px, dtype=float)
        if name == self.name:
            track[self.start:self.start + BURST_FRAMES] = np.nan
        return track


def _burst_start(tracks: list) -> tuple[int, int]:
    """``(track, first hidden frame)`` of the example's burst: of the runs with eight
    detections before and one after, in any track, whose target moves at least 1 px per
    frame before and across it, the one with the median distance across it (visible motion,
    neither the slowest nor the largest jump; the choice reads the truth only)."""
    runs = []
    for position, sequence in enumerate(tracks):
        truth = sequence.centers_px
        for start in range(12, truth.shape[0] - BURST_FRAMES - 1):
            part = truth[start - 8:start + BURST_FRAMES + 1]
            if not np.isfinite(part).all():
                continue
            before = float(np.linalg.norm(part[7] - part[0])) / 7
            across = float(np.linalg.norm(part[-1] - part[7])) / (BURST_FRAMES + 1)
            if min(before, across) >= 1.0:
                runs.append((across, position, start))
    runs.sort()
    return runs[len(runs) // 2][1], runs[len(runs) // 2][2]


def coasting_figure(out: Path) -> None:
    """The coasting picture (module doc)."""
    from uav_common.bag_reader import read_observation_bag
    from uav_predict.analysis.bridging import (
        FILTER,
        MODEL,
        BridgingReport,
        replayed_forecasts,
        search_errors,
    )
    from uav_predict.analysis.plots import draw_search_errors
    from uav_predict.bag_replay import replayed_sequences
    from uav_predict.data.misses import Misses
    from uav_predict.online import OnlinePredictor

    tracks = replayed_sequences(read_observation_bag(SAMPLE_BAG, ''))
    model = OnlinePredictor.load()
    factories = {MODEL: lambda: OnlinePredictor(model.tracker.model, model.tracker.fallback),
                 FILTER: lambda: OnlinePredictor(None, model.tracker.fallback)}
    labels = {MODEL: 'RNN-MDN (self-scored)', FILTER: 'Kalman filter (coasting)'}
    example, start = _burst_start(tracks)
    burst = _Burst(tracks[example].name, start)
    made = {labels[name]: replayed_forecasts(tracks, burst, make())
            for name, make in factories.items()}
    draws = [Misses.parse(SUMMARY_MISSES, seed=seed) for seed in range(SUMMARY_SEEDS)]
    report = BridgingReport(SAMPLE_BAG.name, draws,
                            [search_errors(tracks, misses, factories) for misses in draws],
                            SUMMARY_LARGEST)
    figure = Figure(figsize=(11.0, 4.6), dpi=110)
    FigureCanvasAgg(figure)
    left, right = figure.subplots(1, 2, gridspec_kw={'width_ratios': [1.15, 1.0]})
    _draw_burst(left, tracks[example].centers_px, start, example, made, tracks[example].name)
    draw_search_errors(right, report, labels)
    right.set_title(f'the sample bag, {100 * draws[0].rate:.0f} % of the detections missed '
                    f'in bursts of mean {draws[0].mean_burst:g}', fontsize=9)
    figure.tight_layout()
    figure.savefig(out, format='png', bbox_inches='tight')
    for line in report.lines():
        print(line)


def _draw_burst(axes: Axes, truth: np.ndarray, start: int, track: int,
                made: dict[str, dict[tuple[int, int], Forecast]], name: str) -> None:
    """The example run: detections, the hidden truths, and each predictor's search point
    and 2σ region at each missed frame and at the frame that detects again."""
    from uav_predict.evaluation_figures import example_view, extent_note, hdr_region
    from uav_predict.metrics import COVERAGE_PROBABILITIES

    before = truth[start - 8:start]
    hidden = truth[start:start + BURST_FRAMES]
    again = truth[start + BURST_FRAMES]
    frames = range(start, start + BURST_FRAMES + 1)
    points = {p: np.array([made[p][(track, f - 1)].point_px[0] for f in frames]) for p in made}
    low, high = example_view(np.vstack([before, hidden, again[None], *points.values()]))
    axes.plot(before[:, 0], before[:, 1], 'o-', color='black', ms=4, label='detections')
    axes.plot(hidden[:, 0], hidden[:, 1], 'o', mfc='none', color='black', ms=6,
              label=f'missed ({BURST_FRAMES} frames, truth)')
    axes.plot(*again, 's', color='black', ms=6, label='detected again')
    for (p, path), color in zip(points.items(), ('tab:red', 'tab:blue'), strict=True):
        extents: dict[str, str] = {}
        for f, where in ((start + BURST_FRAMES - 1, 'the last missed frame'),
                         (start + BURST_FRAMES, 'the frame detected again')):
            forecast = made[p][(track, f - 1)]
            extents[where] = hdr_region(axes, low, high, forecast.mean_px[0],
                                        forecast.cov_px2[0], forecast.weight[0],
                                        COVERAGE_PROBABILITIES[0], color,
                                        'solid' if f == start + BURST_FRAMES else 'dashed')
        axes.plot(path[:, 0], path[:, 1], 'x--', color=color, ms=6, lw=1.0,
                  label=f'{p}: search point{extent_note(extents)}')
    axes.set_xlim(low[0], high[0])
    axes.set_ylim(high[1], low[1])  # v down, as in the image
    axes.set_aspect('equal', adjustable='box')
    axes.set_xlabel('u / px')
    axes.set_ylabel('v / px')
    axes.set_title(f'{name}, frames {start}-{start + BURST_FRAMES - 1} hidden\n68.3 % regions: '
                   'last missed frame dashed, the frame detected again solid', fontsize=9)
    axes.grid(alpha=0.3)
    axes.legend(fontsize=7, loc='best')


def robustness_figure(out: Path, summary: Path) -> None:
    """The ratio to the filter at 12 frames per set (all and clean), the paper's marked."""
    with summary.open(encoding='utf-8') as handle:
        rows = [r for r in csv.DictReader(handle) if r['horizon'] == '12']
    sets = list(dict.fromkeys(r['set'] for r in rows))
    ratio = {(r['set'], r['subset']): float(r['ratio_self_scored']) for r in rows}
    figure = Figure(figsize=(7.6, 0.42 * len(sets) + 1.4), dpi=110)
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    y = np.arange(len(sets))[::-1]
    for offset, subset, color in ((0.18, 'all', 'tab:blue'), (-0.18, 'clean', 'tab:orange')):
        values = [ratio.get((name, subset), np.nan) for name in sets]
        axes.barh(y + offset, values, height=0.34, color=color, label=f'{subset} windows')
    axes.axvline(1.0, color='black', lw=1.0)
    for (label, value), style in zip(PAPER.items(), ('--', ':'), strict=True):
        axes.axvline(value, color='tab:red', lw=1.2, ls=style, label=f'{label}: {value:.2f}')
    axes.set_yticks(y, sets, fontsize=8)
    axes.set_xlim(0.4, 1.15)
    axes.set_xlabel('FDE at 12 frames, RNN-MDN (self-scored) / Kalman filter  (< 1: better)')
    axes.legend(fontsize=8, loc='upper left', bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    axes.grid(axis='x', alpha=0.3)
    figure.savefig(out, format='png', bbox_inches='tight')


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--window', type=int, default=None,
                        help='window of the sample bag to draw (default: a typical clean one)')
    args = parser.parse_args()
    FIGURES.mkdir(parents=True, exist_ok=True)
    index = forecast_figure(FIGURES / 'forecast.png', args.window)
    print(f'wrote {FIGURES / "forecast.png"} (window {index} of {SAMPLE_BAG.name})')
    coasting_figure(FIGURES / 'coasting.png')
    print(f'wrote {FIGURES / "coasting.png"}')
    summary = FIGURES / 'robustness.csv'
    if summary.is_file():
        robustness_figure(FIGURES / 'robustness.png', summary)
        print(f'wrote {FIGURES / "robustness.png"} from {summary}')
    else:
        print(f'no {summary}: run scripts/robustness.py --summary {summary} first')
    return 0


if __name__ == '__main__':
    sys.exit(main())
