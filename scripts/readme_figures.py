"""The README's two pictures, from committed inputs only.

* ``docs/figures/forecast.png``: one window of the committed sample bag
  (``bags/anti_uav410_val_sample``) forecast by the committed default model, self-scored as the
  node runs it, beside the Kalman filter: the observed track, the truth and each forecast with
  its 68 % highest-density region at steps 8 and 12 (the evaluation's example picture).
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

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ROOT / 'docs' / 'figures'
SAMPLE_BAG = ROOT / 'bags' / 'anti_uav410_val_sample'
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
    summary = FIGURES / 'robustness.csv'
    if summary.is_file():
        robustness_figure(FIGURES / 'robustness.png', summary)
        print(f'wrote {FIGURES / "robustness.png"} from {summary}')
    else:
        print(f'no {summary}: run scripts/robustness.py --summary {summary} first')
    return 0


if __name__ == '__main__':
    sys.exit(main())
