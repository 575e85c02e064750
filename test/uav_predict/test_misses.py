"""Synthetic missed detections and the tracker's replay of them, offline."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uav_predict.data.misses import Misses
from uav_predict.data.stream import replay_track
from uav_predict.errors import EvaluationError
from uav_predict.predictors.kalman import KalmanCV
from uav_predict.tracker import Observation, Tracker, TrackerConfig

FRAME_NS = 33_333_333


def _runs(mask: np.ndarray) -> list[int]:
    """Lengths of the runs of True in ``mask``."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return (edges[1::2] - edges[0::2]).tolist()


@pytest.mark.parametrize(('rate', 'burst'), [(0.1, None), (0.2, None), (0.3, None),
                                             (0.2, 3.0), (0.3, 3.0)])
def test_the_rate_and_the_mean_burst_are_what_was_asked(rate, burst):
    misses = Misses(rate, burst, seed=1)
    present = np.ones(200_000, dtype=bool)
    hidden = misses.hidden('seq', present)
    assert abs(hidden.mean() - rate) < 0.012, hidden.mean()
    runs = _runs(hidden)
    expected = 1.0 / (1.0 - rate) if burst is None else burst
    assert abs(np.mean(runs) - expected) < 0.06 * expected, (np.mean(runs), expected)
    assert max(runs) <= misses.max_run


@settings(max_examples=40, deadline=None)
@given(st.lists(st.booleans(), min_size=1, max_size=200), st.integers(0, 2**63 - 1),
       st.sampled_from([Misses(0.4), Misses(0.5, 6.0, max_run=8)]))
def test_only_present_frames_are_hidden_never_a_runs_first_and_never_too_many(present, seed,
                                                                                kind):
    present = np.array(present)
    misses = Misses(kind.rate, kind.mean_burst, seed, kind.max_run)
    hidden = misses.hidden('name', present)
    assert not (hidden & ~present).any()
    starts = present & ~np.concatenate([[False], present[:-1]])
    assert not (hidden & starts).any()
    assert max(_runs(hidden), default=0) <= misses.max_run
    np.testing.assert_array_equal(hidden, misses.hidden('name', present))  # reproducible


def test_the_draw_depends_on_the_seed_and_the_name_only():
    present = np.ones(500, dtype=bool)
    a = Misses(0.2, seed=3)
    assert (a.hidden('x', present) != a.hidden('y', present)).any()
    assert (a.hidden('x', present) != Misses(0.2, seed=4).hidden('x', present)).any()
    np.testing.assert_array_equal(a.hidden('x', present)[:300], a.hidden('x', present[:300]))
    track = np.ones((500, 2))
    assert np.isnan(a.apply('x', track)).all(axis=1).tolist() == a.hidden('x', present).tolist()
    assert not Misses(0.0).hidden('x', present).any()


@pytest.mark.parametrize(('text', 'match'), [('abc', 'RATE'), ('0.2:x', 'RATE'),
                                             ('1.5', 'rate'), ('-0.1', 'rate'),
                                             ('0.2:0.5', 'mean_burst'), ('0.2:40', 'mean_burst'),
                                             ('0.9:2', 'rate')])
def test_a_bad_spec_is_one_line_naming_it(text, match):
    with pytest.raises(EvaluationError, match=match) as info:
        Misses.parse(text)
    assert '\n' not in str(info.value) and text in str(info.value)


def test_parse_reads_rate_and_burst():
    assert Misses.parse('0.2') == Misses(0.2)
    assert Misses.parse('0.3:3', seed=5) == Misses(0.3, 3.0, 5)
    assert Misses.parse('0.2:3').label == '20 % in bursts of mean 3'


@settings(max_examples=30, deadline=None)
@given(st.lists(st.sampled_from([True, True, True, False]), min_size=1, max_size=80),
       st.integers(0, 4))
def test_the_offline_replay_is_what_the_tracker_does(present, max_coast):
    """Coasting, ends, the windows read and the model's turn, frame by frame."""
    present = np.array(present)
    track = np.where(present[:, None], np.arange(present.size)[:, None] * [2.0, 1.0], np.nan)
    stream = replay_track(track, model_frames=None, base=4, max_coast=max_coast)
    tracker = Tracker(TrackerConfig(history=4, max_coast_frames=max_coast), None, KalmanCV())
    made = {}
    ids = {}
    for f, uv in enumerate(track):
        for r in tracker.step([Observation('k', (f + 1) * FRAME_NS, uv, 'cam')]):
            made[f] = r
            ids.setdefault(r.track_id, len(ids))
    assert sorted(made) == stream.frame.tolist()
    assert [made[f].coast for f in stream.frame.tolist()] == stream.coast.tolist()
    assert [made[f].length for f in stream.frame.tolist()] == stream.rows.tolist()
    assert [ids[made[f].track_id] for f in stream.frame.tolist()] == stream.segment.tolist()
    windows = stream.windows(track, np.arange(stream.frame.size))
    for m, f in enumerate(stream.frame.tolist()):
        alone = KalmanCV().predict(windows[m:m + 1])
        np.testing.assert_allclose(made[f].prediction.mean_px, alone.mean_px, atol=1e-9)
    assert math.isfinite(float(np.nansum(windows)))
