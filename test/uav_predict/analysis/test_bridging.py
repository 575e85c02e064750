"""The search errors of a replay with hidden detections: which frames are scored, how many
frames after the last detection, and against what."""

from __future__ import annotations

import numpy as np
import pytest

from uav_predict.analysis.bridging import LAST_DETECTION, BridgingReport, search_errors
from uav_predict.online import OnlinePredictor

STEP_PX = np.array([3.0, -1.0])


class HideFrames:
    """Hides the same frames of every track."""

    def __init__(self, frames: list[int]) -> None:
        self.frames = frames

    def apply(self, name: str, track_px: np.ndarray) -> np.ndarray:
        track = np.array(track_px, dtype=float)
        track[self.frames] = np.nan
        return track


def _line(frames: int, start: tuple[float, float]) -> np.ndarray:
    return np.asarray(start) + np.arange(frames)[:, None] * STEP_PX


@pytest.fixture(scope='module')
def kalman() -> OnlinePredictor:
    return OnlinePredictor.load(use_model=False)


def test_frames_are_scored_by_the_frames_since_the_last_detection(kalman):
    tracks = [_line(40, (100.0, 200.0)), _line(30, (400.0, 300.0))]
    made = search_errors(tracks, HideFrames([20, 21, 22]),
                         {'kalman': lambda: OnlinePredictor(None, kalman.tracker.fallback)})
    # every frame but each track's first has a forecast from the frame before
    assert made.since.size == 39 + 29
    first = made.since[:39]
    expected = np.ones(39, dtype=np.int64)
    expected[[20, 21, 22]] = [2, 3, 4]  # frames 21, 22, 23 (index frame - 1)
    assert np.array_equal(first, expected)
    assert np.array_equal(np.flatnonzero(~made.detected), [19, 20, 21, 39 + 19, 39 + 20,
                                                           39 + 21])
    # the last detection held is off by the steps since it, exactly
    step = float(np.linalg.norm(STEP_PX))
    assert made.error_px[LAST_DETECTION] == pytest.approx(made.since * step)
    # the coasting filter bridges a straight line: far closer than the held detection once
    # it has converged, and its region holds the truth
    late = np.arange(made.since.size) % 39 >= 10
    assert (made.error_px['kalman'][late] < 0.3 * made.error_px[LAST_DETECTION][late]).all()
    assert made.inside['kalman'][late, 1].all()
    table = BridgingReport('two lines', [], [made], 4).table()
    assert table['frames'].tolist() == [62, 2, 2, 2]
    assert table[f'{LAST_DETECTION} mean px'] == pytest.approx(np.arange(1, 5) * step)
    assert table['kalman in 95 %'][1:].tolist() == [1.0, 1.0, 1.0]


def test_the_model_is_scored_on_the_same_frames(kalman):
    tracks = [_line(40, (100.0, 200.0))]
    model = OnlinePredictor.load()
    made = search_errors(tracks, HideFrames([25, 26]),
                         {'model': lambda: OnlinePredictor(model.tracker.model,
                                                           model.tracker.fallback),
                          'kalman': lambda: OnlinePredictor(None, kalman.tracker.fallback)})
    assert made.since.size == 39 and np.isfinite(made.error_px['model']).all()
    # (on an exact straight line the model's point is within a pixel of the truth)
    assert (made.error_px['model'][10:] < 1.0).all()


def test_the_command_prints_and_writes_the_table_and_figure(uav_predict, write_track, tmp_path):
    import csv

    track = write_track(tmp_path / 'line.txt', _line(120, (100.0, 200.0)))
    table, png = tmp_path / 'bridging.csv', tmp_path / 'bridging.png'
    result = uav_predict('bridging', str(track), '--misses', '0.3:3', '--draws', '2',
                         '--largest', '4', '--csv', str(table), '--plot', str(png))
    assert result.returncode == 0, result.stderr
    assert '30 % of the detections hidden in bursts of mean 3 frames, 2 draw(s)' in result.stdout
    rows = list(csv.DictReader(table.open(encoding='utf-8')))
    assert [r['frames_since_detection'] for r in rows] == ['1', '2', '3', '4']
    step = float(np.linalg.norm(STEP_PX))
    for r in rows:  # the held detection is off by exactly the steps since it
        assert float(r['last detection mean px']) == pytest.approx(
            int(r['frames_since_detection']) * step)
        assert float(r['rnn_mdn mean px']) < float(r['last detection mean px'])
    assert sum(int(r['frames']) for r in rows) > 150
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_the_command_refuses_bad_input_in_one_line(uav_predict, one_line, write_track,
                                                    tmp_path):
    track = write_track(tmp_path / 'line.txt', _line(40, (100.0, 200.0)))
    assert 'misses' in one_line(uav_predict('bridging', str(track), '--misses', '2'),
                                'bridging')
    assert 'draws' in one_line(uav_predict('bridging', str(track), '--draws', '0'), 'bridging')
    assert 'nowhere' in one_line(uav_predict('bridging', str(tmp_path / 'nowhere')),
                                 'bridging')
    assert '--plot' in one_line(uav_predict('bridging', str(track), '--plot',
                                            str(track / 'x.png')), 'bridging')
