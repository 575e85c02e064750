"""The Python entry point: the README's example runs as printed, and a frame loop gets the
forecasts the tracker makes, per camera and per track id."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from uav_predict.errors import UavPredictError
from uav_predict.online import OnlinePredictor
from uav_predict.predictors.kalman import KalmanConfig, KalmanCV
from uav_predict.track_types import TrackerConfig

ROOT = Path(__file__).resolve().parents[2]
FRAME_NS = 40_000_000


def readme_example() -> str:
    """The Python block of the README's "Python" section."""
    text = (ROOT / 'README.md').read_text(encoding='utf-8')
    section = text.split('\n## Python\n', 1)[1].split('\n## ', 1)[0]
    blocks = re.findall(r'```python\n(.*?)```', section, flags=re.DOTALL)
    assert len(blocks) == 1, section
    return blocks[0]


def test_the_readme_example_runs_as_printed(tmp_path: Path) -> None:
    code = readme_example()
    assert len(code.splitlines()) <= 15
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            cwd=tmp_path, timeout=300)
    assert result.returncode == 0, result.stderr
    source, coast, *point = result.stdout.replace('[', ' ').replace(']', ' ').split()
    assert source == 'rnn_mdn' and coast == '1'  # the missed frame's forecast: coasting
    # the target moves (+3, +1) px a frame: 12 frames after the missed frame 19
    assert np.allclose([float(x) for x in point], [193.0, 231.0], atol=6.0), result.stdout


def _kalman_only(**config: object) -> OnlinePredictor:
    fallback = KalmanCV(KalmanConfig(horizon=12))
    return OnlinePredictor(None, fallback, config=TrackerConfig(**config))  # type: ignore[arg-type]


def test_tracks_are_kept_per_camera_and_id() -> None:
    predictor = _kalman_only()
    for frame in range(5):
        stamp = frame * FRAME_NS
        a = predictor.step(stamp, {1: (10.0 + frame, 20.0), 'x': (50.0, 60.0)}, camera='a')
        b = predictor.step(stamp, {1: (300.0, 200.0 - frame)}, camera='b')
    assert set(a) == {1, 'x'} and set(b) == {1}
    assert a[1].points == 5 and b[1].points == 5 and a[1].source == 'kalman_cv'
    assert a[1].point_px[0, 0] > 14.0 and b[1].point_px[0, 1] < 196.0  # each its own motion
    assert a[1].mean_px.shape == (12, 1, 2) and a[1].cov_px2.shape == (12, 1, 2, 2)
    assert np.allclose(a[1].weight.sum(axis=1), 1.0) and not a[1].coasting
    # an id absent for longer than max_gap_s starts again with its next detection
    later = predictor.step(5 * FRAME_NS + int(1e9), {1: (20.0, 20.0)}, camera='a')
    assert later[1].points == 1


def test_a_missed_id_coasts_and_nan_ends_its_track() -> None:
    predictor = _kalman_only(max_coast_frames=2)
    for frame in range(4):
        made = predictor.step(frame * FRAME_NS, {1: (10.0 + frame, 20.0), 2: (50.0, 60.0)})
    assert not made[1].coasting
    missed = predictor.step(4 * FRAME_NS, {2: (50.0, 60.0)})  # 1 not detected
    assert list(missed) == [2, 1] and missed[1].coast == 1 and missed[1].coasting
    assert missed[1].points == 5  # its missed frame is in its history
    assert missed[1].point_px[0, 0] == pytest.approx(15.0, abs=0.5)  # where it is by now
    ended = predictor.step(5 * FRAME_NS, {1: (15.0, 20.0), 2: (np.nan, np.nan)})
    assert list(ended) == [1] and ended[1].coast == 0 and ended[1].points == 6
    coasts = [predictor.step((6 + k) * FRAME_NS, {}).get(1) for k in range(3)]
    assert [c.coast if c else None for c in coasts] == [1, 2, None]  # max_coast_frames=2


def test_the_model_answers_once_a_track_is_long_enough() -> None:
    predictor = OnlinePredictor.load()
    assert predictor.uses_model and predictor.horizon == 12
    sources = [predictor.step(k * FRAME_NS, {0: (100.0 + 2 * k, 100.0)})[0].source
               for k in range(10)]
    assert sources == ['kalman_cv'] * 7 + ['rnn_mdn'] * 3


def test_a_model_that_cannot_be_loaded_falls_back_to_the_filter(tmp_path: Path) -> None:
    predictor = OnlinePredictor.load(tmp_path / 'nonexistent')
    assert not predictor.uses_model and predictor.description.startswith('kalman_cv only')
    assert predictor.step(0, {3: (1.0, 2.0)})[3].source == 'kalman_cv'


@pytest.mark.parametrize(('stamp', 'detections'), [
    (1.5, {1: (0.0, 0.0)}), (True, {1: (0.0, 0.0)}), (0, {1: (0.0,)}), (0, {1: 'ab'}),
])
def test_bad_frames_are_one_clear_error(stamp: object, detections: object) -> None:
    with pytest.raises(UavPredictError) as info:
        _kalman_only().step(stamp, detections)  # type: ignore[arg-type]
    assert '\n' not in str(info.value)


def test_a_lost_target_gets_no_forecast() -> None:
    predictor = _kalman_only()
    predictor.step(0, {1: (5.0, 5.0)})
    lost = {1: (float('nan'), float('nan')), 2: (1.0, 1.0)}
    assert predictor.step(FRAME_NS, lost).keys() == {2}
