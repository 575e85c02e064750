"""The example pictures show what a person compares: zoomed on the track, the truth and the
forecast means, the regions clipped to that view and named in a legend off the data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.image import imread

from uav_predict.data.windows import Windows
from uav_predict.evaluation_figures import (
    example_figure,
    example_view,
    extent_note,
    metrics_markdown,
    plot_example,
)
from uav_predict.metrics import MetricRow
from uav_predict.predictors.base import Prediction

STEPS = 12


def _windows(image_size: tuple[float, float] = (640.0, 512.0)) -> Windows:
    observed = np.stack([300 + 2.0 * np.arange(8), 250 + 0.5 * np.arange(8)], axis=1)
    future = np.stack([316 + 2.0 * np.arange(STEPS), 254 + 0.5 * np.arange(STEPS)], axis=1)
    return Windows(observed[None], future[None], np.array([True]), np.array(['seq']),
                   np.array([0]), np.array([image_size]), np.array([[320.0, 256.0]]))


def _wide_mixture(future_px: np.ndarray) -> Prediction:
    """A tight component on the truth and a 5 % component 1,000 px wide (the shape that
    makes a figure scaled to every component unreadable)."""
    mean = np.stack([future_px, future_px + 3.0], axis=1)[None]  # [1, N, 2, 2]
    cov = np.stack([np.tile(np.eye(2) * 4.0, (STEPS, 1, 1)),
                    np.tile(np.eye(2) * 1e6, (STEPS, 1, 1))], axis=1)[None]
    weight = np.tile([0.95, 0.05], (1, STEPS, 1))
    return Prediction(mean, cov, weight)


def test_the_view_holds_the_track_truth_and_means_with_a_margin() -> None:
    points = np.array([[100.0, 200.0], [140.0, 202.0], [np.nan, np.nan]])
    low, high = example_view(points)
    assert (low < [100, 200]).all() and (high > [140, 202]).all()
    span = high - low
    assert span.min() >= 0.75 * span.max() - 1e-9  # not a thin strip for a straight track
    assert span.max() < 100  # 40 px of track: a zoom, not the image


def test_a_wide_mixture_does_not_zoom_the_picture_out(tmp_path: Path) -> None:
    """A 1,000 px component: the picture stays on the track (its axes span tens of pixels,
    not thousands), the legend sits beside the axes and says the region is not all in view."""
    windows = _windows()
    predictions = {'rnn_mdn': _wide_mixture(windows.future_px[0]),
                   'kalman_cv': Prediction.gaussian(windows.future_px + 1.0,
                                                    np.tile(np.eye(2) * 9.0, (1, STEPS, 1, 1)))}
    path = plot_example(tmp_path / 'example.png', windows, 0, predictions)
    assert imread(path).shape[0] > 100
    figure = example_figure(windows, 0, predictions, probability=0.9545)
    figure.canvas.draw()
    axes = figure.axes[0]
    (u_low, u_high), (v_high, v_low) = axes.get_xlim(), axes.get_ylim()
    assert v_high > v_low  # drawn like the image: v grows downwards
    assert u_high - u_low < 120 and v_high - v_low < 120
    legend = axes.get_legend()
    texts = [t.get_text() for t in legend.get_texts()]
    assert 'observed' in texts and 'ground truth' in texts
    # its 2σ region holds far more than the view; the filter's (3 px) is in view: no note
    assert 'RNN-MDN (region at 8 and 12 holds the view)' in texts, texts
    assert 'Kalman filter (CV)' in texts
    renderer = figure.canvas.get_renderer()
    box, legend_box = axes.get_window_extent(renderer), legend.get_window_extent(renderer)
    assert legend_box.x0 >= box.x1  # beside the data, not on it


def test_the_image_border_is_drawn_only_where_it_is_in_view() -> None:
    labels = []
    for size in ((640.0, 512.0), (330.0, 512.0), (0.0, 0.0)):
        windows = _windows(size)
        kalman = Prediction.gaussian(windows.future_px + 1.0,
                                     np.tile(np.eye(2) * 9.0, (1, STEPS, 1, 1)))
        figure = example_figure(windows, 0, {'kalman_cv': kalman})
        labels.append([t.get_text() for t in figure.axes[0].get_legend().get_texts()])
    assert not any(t.startswith('image border') for t in labels[0])  # far outside the view
    assert 'image border (330 x 512 px)' in labels[1]  # its right edge crosses the track
    assert not any(t.startswith('image border') for t in labels[2])  # size unknown


def test_the_legend_note_names_the_steps() -> None:
    assert extent_note({8: 'inside', 12: 'inside'}) == ''
    assert extent_note({8: 'beyond', 12: 'covers'}) == (
        ' (region at 8 reaches past the view; 12 holds the view)')
    assert extent_note({8: 'beyond', 12: 'beyond'}) == (
        ' (region at 8 and 12 reaches past the view)')


def _rows(all_windows: int, clean_windows: int) -> list[MetricRow]:
    return [MetricRow('kalman_cv', subset, h, 1.0, 0.5, 0.9, 0.7, 3.0, 0.7, 0.95, 0.7, 0.95,
                      count)
            for subset, count in (('all', all_windows), ('clean', clean_windows))
            for h in (8, 10, 12)]


def test_one_table_when_every_window_is_clean() -> None:
    both = metrics_markdown(_rows(91, 60))
    assert '## All windows (91 windows)' in both and '## Clean windows (60 windows)' in both
    one = metrics_markdown(_rows(91, 91))
    assert '## All windows (91 windows; every window is clean)' in one
    assert 'Clean windows' not in one
    assert one.count('| Kalman filter (CV) | 12 |') == 1
