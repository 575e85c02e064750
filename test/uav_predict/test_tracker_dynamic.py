"""Dynamic tracks of multi-target frames: creation by id, ends, eviction, the track bound,
bounded memory over ever-new ids, and the batched frame path against the per-key path.

Real predictors throughout: the vectorised Kalman filter and a small, untrained LSTM-MDN.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_tracker import FRAME_NS, kalman, small_model

from uav_common.errors import ConfigError
from uav_predict.tracker import Observation, Tracker, TrackerConfig

TOPIC = '/cam/detections'


def key(target_id: int) -> str:
    return f'{TOPIC}#{target_id}'


def frame(tracker: Tracker, f: int, ids: list[int], uv: np.ndarray | None = None,
          *, stamp_ns: int | None = None) -> dict[int, object]:
    """Feed frame ``f`` with targets ``ids`` (on a line unless ``uv``); ``{id: batch row}``."""
    if uv is None:
        uv = np.array([[100.0 + 3.0 * (f % 100) + 10.0 * (i % 40), 200.0 + 0.5 * (f % 100)]
                       for i in ids]).reshape(-1, 2)
    batches = tracker.step_frame(TOPIC, f * FRAME_NS if stamp_ns is None else stamp_ns,
                                 'cam', [key(i) for i in ids], uv, np.array(ids, dtype=np.int64))
    out = {}
    for batch in batches:
        for j, label in enumerate(batch.labels.tolist()):
            out[label] = (batch.source, int(batch.lengths[j]),
                          batch.prediction.select(slice(j, j + 1)), int(batch.coast[j]))
    return out


def test_new_config_fields_are_validated():
    with pytest.raises(ConfigError, match='track_timeout_s'):
        TrackerConfig(track_timeout_s=0.0)
    with pytest.raises(ConfigError, match='track_timeout_s'):
        TrackerConfig(track_timeout_s=math.inf)
    with pytest.raises(ConfigError, match='max_tracks'):
        TrackerConfig(max_tracks=0)


def test_ids_appear_and_disappear_across_frames():
    tracker = Tracker(TrackerConfig(), None, kalman())
    assert set(frame(tracker, 1, [1, 2])) == {1, 2}
    got = frame(tracker, 2, [2, 3])  # 1 is missed: it coasts
    assert {i: coast for i, (_, _, _, coast) in got.items()} == {1: 1, 2: 0, 3: 0}
    got = frame(tracker, 3, [1, 2, 3])  # 1 is back, its missed frame in its history
    assert {i: length for i, (_, length, _, _) in got.items()} == {1: 3, 2: 3, 3: 2}
    assert tracker.stats.tracks_started == 3
    got = frame(tracker, 4, [])  # nothing seen: every track coasts
    assert {i: coast for i, (_, _, _, coast) in got.items()} == {1: 1, 2: 1, 3: 1}
    assert tracker.live_count == 3 and tracker.stats.coasted == 4


def test_nan_ends_a_track_and_a_backwards_stamp_restarts_it():
    tracker = Tracker(TrackerConfig(), None, kalman())
    for f in range(1, 4):
        frame(tracker, f, [7, 8])
    got = frame(tracker, 4, [7, 8], np.array([[math.nan, math.nan], [50.0, 60.0]]))
    assert set(got) == {8}  # the NaN point of an id ends its track
    assert tracker.stats.tracks_ended['ended'] == 1
    assert key(7) not in tracker.live_tracks()
    # the stream restarts a little earlier (within the timeout): 8 restarts, 7 starts anew
    got = frame(tracker, 3, [7, 8], stamp_ns=3 * FRAME_NS)
    assert {i: length for i, (_, length, _, _) in got.items()} == {7: 1, 8: 1}
    assert tracker.stats.tracks_ended['stamp went backwards'] == 1


def test_tracks_left_behind_by_their_topic_are_evicted_after_the_timeout():
    tracker = Tracker(TrackerConfig(track_timeout_s=0.5), None, kalman())
    frame(tracker, 1, [1, 2])
    assert frame(tracker, 2, [2])[1][3] == 1  # 1 coasts
    assert tracker.live_count == 2
    # 0.5 s after frame 2 (15 frames) both tracks are still within the timeout
    frame(tracker, 17, [], stamp_ns=17 * FRAME_NS - 1)  # ... and end on the gap instead
    assert tracker.stats.tracks_ended['gap'] == 2 and tracker.live_count == 0
    frame(tracker, 18, [1, 2])
    frame(tracker, 34, [2])  # 16 frames later: the tracks are evicted first, 2 starts anew
    assert set(tracker.live_tracks()) == {key(2)}
    assert tracker.stats.tracks_ended['timeout'] == 2
    assert tracker.stats.tracks_evicted == 2
    # a restarted stream (stamps far back) evicts what is left of the old one
    frame(tracker, 1, [5], stamp_ns=FRAME_NS // 2)
    assert set(tracker.live_tracks()) == {key(5)}
    # another topic's frames never evict this one's tracks
    tracker.step_frame('/other', 10_000 * FRAME_NS, 'cam', ['/other#1'], np.array([[1.0, 2]]))
    assert key(5) in tracker.live_tracks()
    assert tracker.evict_group(TOPIC) == 1 and tracker.stats.tracks_ended['idle'] == 1
    assert tracker.evict_keys(['/other#1', '/nothing']) == 1
    assert tracker.live_count == 0


def test_tracks_beyond_max_tracks_are_refused_and_counted(caplog):
    tracker = Tracker(TrackerConfig(max_tracks=3), None, kalman())
    got = frame(tracker, 1, [1, 2, 3, 4, 5])
    assert set(got) == {1, 2, 3}
    assert tracker.stats.refused_tracks == 2
    assert 'max_tracks' in caplog.text
    got = frame(tracker, 2, [1, 4])  # still full: 4 is refused again, 1 goes on, 2, 3 coast
    assert set(got) == {1, 2, 3} and tracker.stats.refused_tracks == 3
    frame(tracker, 3, [2], np.array([[math.nan, math.nan]]))  # 2 ends: room for one
    assert set(frame(tracker, 4, [4, 5])) == {1, 3, 4}
    assert tracker.live_count == 3


def test_ten_thousand_distinct_ids_keep_the_state_bounded():
    model = small_model(observed=4)
    tracker = Tracker(TrackerConfig(track_timeout_s=0.3, max_gap_s=0.25), model, kalman())
    per_frame, life = 10, 6  # each id is seen for 6 frames, 10 ids per frame
    coast = TrackerConfig().max_coast_frames  # then coasts, and ends at its next miss
    peak = 0
    next_id = 0
    alive: list[tuple[int, int]] = []  # (id, frames left)
    for f in range(1, 6001):
        alive = [(i, n - 1) for i, n in alive if n > 1]
        while len(alive) < per_frame:
            alive.append((next_id, life))
            next_id += 1
        frame(tracker, f, [i for i, _ in alive])
        peak = max(peak, tracker.live_count)
        if next_id >= 10_000:
            break
    assert next_id >= 10_000
    # live: those seen or coasting (ids leave after `life` frames, end `coast` frames later)
    bound = per_frame * (coast + 1 + life) // life + per_frame
    assert peak <= bound, (peak, bound)
    assert tracker.stats.tracks_started == next_id
    assert sum(tracker.stats.tracks_ended.values()) >= next_id - bound
    # every per-track store is bounded by the peak, not by the ids seen
    assert len(tracker._row_of) == tracker.live_count
    assert tracker._length.size <= 2 * max(peak, 16)
    assert len(tracker._scoring._row_of) <= tracker.live_count
    assert len(tracker._scoring._made_at) <= 2 * max(peak, 16)
    assert len(tracker._group_index) == 1


def test_a_frame_equals_the_same_observations_through_step():
    """The batched frame path and the per-observation path are one implementation."""
    a = Tracker(TrackerConfig(max_coast_frames=3), small_model(observed=4), kalman())
    b = Tracker(TrackerConfig(max_coast_frames=3), small_model(observed=4), kalman())
    rng = np.random.default_rng(3)
    for f in range(1, 25):
        ids = sorted(rng.choice(6, size=rng.integers(0, 6), replace=False).tolist())
        uv = rng.uniform(0, 600, (len(ids), 2))
        keys = [key(i) for i in ids]
        missed = [k for k in b.live_tracks() if k not in keys]  # the frame's misses
        batches = a.step_frame(TOPIC, f * FRAME_NS, 'cam', keys, uv, np.array(ids, np.int64))
        results = b.step([Observation(k, f * FRAME_NS, uv[j], 'cam') for j, k in enumerate(keys)]
                         + [Observation(k, f * FRAME_NS, np.full(2, math.nan), 'cam')
                            for k in missed])
        by_key = {r.observation.key: r for r in results}
        rows = [(batch, j, int(label)) for batch in batches
                for j, label in enumerate(batch.labels)]
        assert sorted(key(label) for _, _, label in rows) == sorted(by_key)
        for batch, j, label in rows:
            expected = by_key[key(label)]
            assert batch.source == expected.source
            assert int(batch.coast[j]) == expected.coast
            assert int(batch.lengths[j]) == expected.length
            np.testing.assert_array_equal(batch.prediction.mean_px[j],
                                          expected.prediction.mean_px[0])
            np.testing.assert_array_equal(batch.prediction.cov_px2[j],
                                          expected.prediction.cov_px2[0])


frames_strategy = st.lists(
    st.tuples(st.integers(1, 40),  # frames advanced (1 = the next frame)
              st.sets(st.integers(0, 7), max_size=6),  # ids seen
              st.sets(st.integers(0, 7), max_size=2)),  # of them, reported lost (NaN)
    min_size=1, max_size=40)


@settings(max_examples=40, deadline=None)
@given(frames_strategy)
def test_eviction_never_changes_a_prediction(frames):
    """An evicted track (after at least ``max_gap_s``) would have ended on a gap at its next
    observation: the predictions equal those of a tracker that never evicts."""
    evicting = Tracker(TrackerConfig(track_timeout_s=0.01), None, kalman())  # max_gap_s: 0.25
    keeping = Tracker(TrackerConfig(track_timeout_s=3600.0), None, kalman())  # the longest
    f = 0
    for advance, ids, lost in frames:
        f += advance
        order = sorted(ids)
        uv = np.array([[math.nan, math.nan] if i in lost else [10.0 * i + f, 5.0 * f]
                       for i in order]).reshape(-1, 2)
        got = frame(evicting, f, order, uv)
        want = frame(keeping, f, order, uv)
        assert got.keys() == want.keys()
        for i in got:
            assert got[i][:2] == want[i][:2] and got[i][3] == want[i][3]
            np.testing.assert_array_equal(got[i][2].mean_px, want[i][2].mean_px)
        assert evicting.live_count <= keeping.live_count


observations_strategy = st.lists(
    st.tuples(st.sampled_from(['/a', '/b', '/c']),
              st.sampled_from([1, 1, 1, 1, 2, 9, 0, -2]),  # frames since the key's last
              st.booleans()),  # seen (False: NaN)
    min_size=1, max_size=60)


@pytest.fixture(scope='module')
def shared_model():
    return small_model(observed=4)


@settings(max_examples=25, deadline=None)
@given(observations_strategy, st.lists(st.integers(1, 8), min_size=1, max_size=30),
       st.booleans())
def test_batching_never_changes_a_prediction(shared_model, sequence, cuts, self_scoring):
    """Observations stepped one by one or in batches of any size (a key several times in
    one batch included) get the same predictions, self-scored or not."""
    frame_of = {'/a': 0, '/b': 0, '/c': 0}
    observations = []
    for key, advance, seen in sequence:
        frame_of[key] += advance
        f = frame_of[key]
        uv = [100.0 + 3.0 * f, 50.0 + 0.5 * f * f] if seen else [math.nan, math.nan]
        observations.append(Observation(key, 10 * FRAME_NS + f * FRAME_NS, np.array(uv), 'cam'))
    config = TrackerConfig(self_scoring=self_scoring)
    one_by_one = Tracker(config, shared_model, kalman())
    batched = Tracker(config, shared_model, kalman())
    expected = [r for o in observations for r in one_by_one.step([o])]
    got, start = [], 0
    for size in cuts * (len(observations) // len(cuts) + 1):
        if start >= len(observations):
            break
        got += batched.step(observations[start:start + size])
        start += size
    assert [(r.observation, r.length, r.source) for r in got] == \
        [(r.observation, r.length, r.source) for r in expected]
    for a, b in zip(got, expected, strict=True):
        np.testing.assert_allclose(a.prediction.mean_px, b.prediction.mean_px, rtol=1e-6)
        # (a small entry of a merged covariance, its spread term, carries the model's float32
        # noise on the means: compared at the covariance's own scale)
        np.testing.assert_allclose(a.prediction.cov_px2, b.prediction.cov_px2, rtol=1e-6,
                                   atol=1e-6 * float(np.abs(b.prediction.cov_px2).max()))
        np.testing.assert_allclose(a.prediction.weight, b.prediction.weight, rtol=1e-6)
    assert batched.live_tracks() == one_by_one.live_tracks()
    assert batched.stats.tracks_ended == one_by_one.stats.tracks_ended


coordinate = st.one_of(st.floats(-2e5, 2e5), st.sampled_from([math.nan, math.inf, -math.inf,
                                                               1e300]))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.integers(-3, 3), st.lists(st.tuples(coordinate, coordinate),
                                                        max_size=6)),
                min_size=1, max_size=12))
def test_any_frame_content_gives_finite_predictions_for_the_valid_targets(frames):
    tracker = Tracker(TrackerConfig(max_tracks=4), None, kalman())
    f = 100
    for advance, points in frames:
        f += advance
        uv = np.array(points, dtype=float).reshape(-1, 2)
        live = {int(k.rpartition('#')[2]) for k in tracker.live_tracks()}
        got = frame(tracker, f, list(range(len(points))), uv)
        valid = {i for i, p in enumerate(uv) if np.isfinite(p).all() and np.abs(p).max() <= 1e5}
        assert set(got) <= valid | (live - set(range(len(points))))  # or coasting
        for _, _, prediction, _ in got.values():
            assert np.isfinite(prediction.mean_px).all() and np.isfinite(prediction.cov_px2).all()
        assert tracker.live_count <= 4
    stats = tracker.stats
    assert stats.predictions - stats.coasted + stats.refused_tracks + \
        stats.invalid_observations <= stats.observations
