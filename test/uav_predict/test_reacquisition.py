"""The re-acquisition table: error, at the frame a target is seen again, of the coasting
forecast made at the last frame of a real gap."""

from __future__ import annotations

import numpy as np
import pytest

from uav_predict.data.windows import cut_windows
from uav_predict.evaluation import evaluate_predictors
from uav_predict.predictors.kalman import KalmanCV
from uav_predict.predictors.last_point import LastPoint
from uav_predict.predictors.linear import LinearLeastSquares
from uav_predict.reacquisition import reacquisition_markdown, real_gaps


def _tracks() -> list[np.ndarray]:
    """Straight lines at 2 px/frame with real gaps of 1, 4 and 20 frames (the last one is
    longer than max_coast_frames: the track ends there, no coasting forecast)."""
    out = []
    for gap_at, length in ((40, 1), (30, 4), (35, 20)):
        track = np.stack([100.0 + 2.0 * np.arange(90), np.full(90, 50.0)], axis=1)
        track[gap_at:gap_at + length] = np.nan
        out.append(track)
    return out


def test_the_real_gaps_that_a_track_coasts_through():
    gaps = real_gaps(_tracks(), max_coast=12)
    assert [(g.sequence, g.last_missed, g.frames) for g in gaps] == [
        ('track_0', 40, 1), ('track_1', 33, 4)]
    np.testing.assert_array_equal(gaps[1].truth_px, [100.0 + 2.0 * 34, 50.0])


def test_each_predictor_expects_the_target_where_it_coasted_to():
    tracks = _tracks()
    rows: list = []
    evaluate_predictors([KalmanCV(), LinearLeastSquares(), LastPoint()], cut_windows(tracks),
                        tracks=tracks, reacquisition=rows)
    by = {(r.model, r.gap): r for r in rows}
    assert {r.gap for r in rows} == {'1', '3-5'} and all(r.gaps == 1 for r in rows)
    for gap, frames in (('1', 1), ('3-5', 4)):
        # the line is exact: the filter and the least-squares line coast onto it
        assert by[('linear', gap)].error_mean == pytest.approx(0.0, abs=1e-6)
        assert by[('kalman_cv', gap)].error_mean < 0.5
        # the last point stays where the target was last seen: (frames + 1) steps behind
        assert by[('last_point', gap)].error_mean == pytest.approx(2.0 * (frames + 1))
    lines = reacquisition_markdown(rows)
    assert lines[0] == '## Re-acquisition after real gaps'
    assert '| 3-5 | 1 |' in '\n'.join(lines)
    assert reacquisition_markdown([]) == []
