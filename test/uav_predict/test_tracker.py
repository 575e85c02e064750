"""The online tracker core: track contract, bounded history, batching, fallback routing.

Uses the real predictors: the vectorised Kalman filter and a (small, untrained) LSTM-MDN.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from uav_common.errors import ConfigError
from uav_predict.errors import UavPredictError
from uav_predict.model import MdnLstm, ModelConfig
from uav_predict.predictors.kalman import KalmanConfig, KalmanCV
from uav_predict.predictors.rnn_mdn import RnnMdnPredictor
from uav_predict.tracker import Observation, Tracker, TrackerConfig

FRAME_NS = 33_333_333  # 30 Hz


def small_model(observed: int = 8, horizon: int = 12, seed: int = 0) -> RnnMdnPredictor:
    torch.manual_seed(seed)
    config = ModelConfig(observed=observed, horizon=horizon, embedding_size=8, hidden_size=8,
                         head_size=8)
    return RnnMdnPredictor(MdnLstm(config), num_threads=1)


def kalman(horizon: int = 12) -> KalmanCV:
    return KalmanCV(KalmanConfig(horizon=horizon))


def obs(key: str, frame: int, u: float, v: float, *, offset_ns: int = 0) -> Observation:
    return Observation(key, frame * FRAME_NS + offset_ns, np.array([u, v]), 'cam')


def line(key: str, frames: range, *, speed: float = 3.0) -> list[Observation]:
    return [obs(key, f, 100.0 + speed * f, 200.0 - 0.5 * speed * f) for f in frames]


def test_config_validation_names_the_field():
    with pytest.raises(ConfigError, match='max_gap_s'):
        TrackerConfig(max_gap_s=0.0)
    with pytest.raises(ConfigError, match='max_gap_s'):
        TrackerConfig(max_gap_s=math.nan)
    with pytest.raises(ConfigError, match='history'):
        TrackerConfig(history=0)


def test_fallback_must_accept_one_point():
    class NeedsTwo:
        name, min_observations, horizon = 'needs_two', 2, 12

    with pytest.raises(ValueError, match='needs_two'):
        Tracker(TrackerConfig(), None, NeedsTwo())  # type: ignore[arg-type]


def test_young_tracks_use_the_fallback_until_the_model_has_enough_points():
    model = small_model(observed=8)
    tracker = Tracker(TrackerConfig(), model, kalman())
    sources, lengths = [], []
    for o in line('/a', range(12)):
        (result,) = tracker.step([o])
        sources.append(result.source)
        lengths.append(result.length)
        assert result.observation is o
        assert result.prediction.batch == 1 and result.prediction.horizon == 12
    assert sources == ['kalman_cv'] * 7 + ['rnn_mdn'] * 5
    assert lengths == [1, 2, 3, 4, 5, 6, 7, 8, 8, 8, 8, 8]  # history bounded by the model's T


def test_all_ready_tracks_go_into_one_model_call_with_unchanged_results():
    model = small_model(observed=8)
    tracker = Tracker(TrackerConfig(self_scoring=False), model, kalman())  # the raw model
    keys = [f'/uav{i}/observation' for i in range(5)]
    speeds = [1.0, -2.0, 3.5, 0.0, 7.0]
    for f in range(7):
        tracker.step([line(k, range(f, f + 1), speed=s)[0]
                      for k, s in zip(keys, speeds, strict=True)])
    # a sixth, young track joins the same step: it must go to the fallback
    step = [line(k, range(7, 8), speed=s)[0] for k, s in zip(keys, speeds, strict=True)]
    step.append(obs('/young', 7, 10.0, 10.0))
    calls_before = tracker.stats.calls['rnn_mdn']
    results = tracker.step(step)
    assert tracker.stats.calls['rnn_mdn'] == calls_before + 1
    assert tracker.stats.model_batch_sizes[5] == 1
    assert [r.source for r in results] == ['rnn_mdn'] * 5 + ['kalman_cv']
    # batching must not change any track's prediction
    for r, k, s in zip(results[:5], keys, speeds, strict=True):
        window = np.array([o.uv_px for o in line(k, range(8), speed=s)])
        alone = model.predict(window[None])
        np.testing.assert_allclose(r.prediction.mean_px, alone.mean_px, rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(r.prediction.cov_px2, alone.cov_px2, rtol=1e-4, atol=1e-4)


def test_a_nan_coasts_the_track_and_the_detection_continues_it():
    tracker = Tracker(TrackerConfig(), None, kalman())
    first = [tracker.step([o])[0].track_id for o in line('/a', range(3))]
    assert len(set(first)) == 1
    (coasting,) = tracker.step([obs('/a', 3, math.nan, math.nan)])
    assert coasting.track_id == first[0] and coasting.coast == 1 and coasting.length == 4
    # the coasting forecast is the filter's through the missed frame: step 1 of it is the
    # step 2 of the forecast made at the last detection
    window = np.array([o.uv_px for o in line('/a', range(3))])
    np.testing.assert_allclose(coasting.prediction.mean_px[0, 0],
                               kalman().predict(window[None]).mean_px[0, 1], atol=1e-9)
    (after,) = tracker.step(line('/a', range(4, 5)))
    assert after.track_id == first[0] and after.coast == 0 and after.length == 5
    assert tracker.stats.coasted == 1 and tracker.stats.tracks_ended['not seen'] == 0


def test_misses_beyond_max_coast_frames_or_an_explicit_end_end_the_track():
    tracker = Tracker(TrackerConfig(max_coast_frames=2), None, kalman())
    (start,) = tracker.step(line('/a', range(1)))
    coasts = [tracker.step([obs('/a', f, math.nan, math.nan)]) for f in (1, 2, 3)]
    assert [c[0].coast for c in coasts[:2]] == [1, 2] and coasts[2] == []
    assert '/a' not in tracker.live_tracks()
    assert tracker.stats.tracks_ended['not seen'] == 1
    (again,) = tracker.step(line('/a', range(4, 5)))
    assert again.track_id != start.track_id and again.length == 1
    ended = Observation('/a', 5 * FRAME_NS, np.array([math.nan, math.nan]), 'cam', ended=True)
    assert tracker.step([ended]) == [] and '/a' not in tracker.live_tracks()
    assert tracker.stats.tracks_ended['ended'] == 1
    # with max_coast_frames=0 every miss ends its track
    strict = Tracker(TrackerConfig(max_coast_frames=0), None, kalman())
    strict.step(line('/a', range(2)))
    assert strict.step([obs('/a', 2, math.nan, math.nan)]) == []
    assert strict.live_count == 0


def test_a_coasting_model_track_reads_its_history_with_the_hole():
    model = small_model(observed=4)
    tracker = Tracker(TrackerConfig(self_scoring=False), model, kalman())
    forwards = []
    complete = model._predict_complete
    model._predict_complete = lambda w, f: forwards.append(len(w)) or complete(w, f)
    observations = line('/a', range(10))
    seen = [o for f, o in enumerate(observations) if f not in (5, 8)]
    made = []
    for f, o in enumerate(observations):
        miss = obs('/a', f, math.nan, math.nan)
        made.append(tracker.step([miss if f in (5, 8) else o])[0])
    assert [r.coast for r in made] == [0, 0, 0, 0, 0, 1, 0, 0, 1, 0]
    assert {r.track_id for r in made} == {made[0].track_id}
    assert all(r.source == 'rnn_mdn' for r in made[3:])
    # one forward per frame: a coasting track reuses the forecast of its last detection
    assert forwards == [1] * 7
    model._predict_complete = complete
    # at frame 8 the model read the window up to frame 7 (the hole at 5 filled) then coasted
    window = np.array([o.uv_px for o in observations[:9]])
    window[[5, 8]] = np.nan
    alone = model.predict(window[None, -5:])
    np.testing.assert_allclose(made[8].prediction.mean_px, alone.mean_px, atol=1e-4)
    assert len(seen) == 8


@pytest.mark.parametrize('offset_frames', [-1, 0])
def test_stamp_going_backwards_or_repeating_starts_a_new_track(offset_frames):
    tracker = Tracker(TrackerConfig(), None, kalman())
    ids = [tracker.step([o])[0].track_id for o in line('/a', range(5))]
    (again,) = tracker.step([obs('/a', 4 + offset_frames, 1.0, 2.0)])
    assert again.track_id != ids[-1] and again.length == 1
    assert tracker.stats.tracks_ended['stamp went backwards'] == 1


def test_gap_longer_than_the_parameter_starts_a_new_track():
    tracker = Tracker(TrackerConfig(max_gap_s=0.1), None, kalman())
    (a,) = tracker.step([obs('/a', 0, 1.0, 1.0)])
    (b,) = tracker.step([obs('/a', 3, 2.0, 2.0)])  # 0.1 s later: not longer than the gap
    (c,) = tracker.step([obs('/a', 7, 3.0, 3.0)])  # 0.133 s later
    assert a.track_id == b.track_id != c.track_id
    assert (b.length, c.length) == (2, 1)
    assert tracker.stats.tracks_ended['gap'] == 1


def test_malformed_observations_never_crash():
    tracker = Tracker(TrackerConfig(), None, kalman())
    tracker.step(line('/a', range(3)))
    bad = [Observation('/a', 10 * FRAME_NS, np.array([math.inf, 1.0])),
           Observation('/b', FRAME_NS, np.array([1.0, 2.0, 3.0])),
           Observation('/c', None, np.array([1.0, 2.0])),  # type: ignore[arg-type]
           Observation('/d', FRAME_NS, np.array([])),
           Observation('/e', FRAME_NS, np.array([5.0, 6.0]))]
    results = tracker.step(bad)
    assert [r.observation.key for r in results] == ['/e']
    assert set(tracker.live_tracks()) == {'/e'}


def test_same_key_twice_in_one_step_predicts_from_each_state():
    tracker = Tracker(TrackerConfig(), None, kalman())
    results = tracker.step(line('/a', range(4)))
    assert [r.length for r in results] == [1, 2, 3, 4]
    assert len({r.track_id for r in results}) == 1
    # the last prediction is the one from the full track
    full = kalman().predict(np.array([o.uv_px for o in line('/a', range(4))])[None])
    np.testing.assert_allclose(results[-1].prediction.mean_px, full.mean_px)


def test_a_model_returning_non_finite_values_is_replaced_by_the_fallback(caplog):
    model = small_model(observed=4)
    with torch.no_grad():
        for p in model.model.parameters():
            p.fill_(math.nan)  # a corrupt model: real network, broken weights
    tracker = Tracker(TrackerConfig(), model, kalman())
    results = [tracker.step([o])[0] for o in line('/a', range(6))]
    assert [r.source for r in results] == ['kalman_cv'] * 6
    assert all(np.isfinite(r.prediction.mean_px).all() for r in results)
    assert tracker.stats.model_failures == 3
    assert 'model rnn_mdn failed' in caplog.text


def test_history_without_a_model_and_reconfigure():
    tracker = Tracker(TrackerConfig(history=5), None, kalman())
    lengths = [tracker.step([o])[0].length for o in line('/a', range(8))]
    assert lengths == [1, 2, 3, 4, 5, 5, 5, 5]
    tracker.reconfigure(TrackerConfig(history=3))
    assert tracker.live_tracks() == {'/a': 3}
    assert tracker.step(line('/a', range(8, 9)))[0].length == 3
    # the model's window wins over a smaller history
    with_model = Tracker(TrackerConfig(history=2), small_model(observed=6), kalman())
    assert with_model.history == 6 + TrackerConfig().max_coast_frames  # and what it may coast


def test_a_position_model_gets_each_cameras_image_frame(caplog):
    torch.manual_seed(3)
    model = RnnMdnPredictor(MdnLstm(ModelConfig(embedding_size=8, hidden_size=8, head_size=8,
                                                position_input=True)), num_threads=1)
    tracker = Tracker(TrackerConfig(self_scoring=False), model, kalman())  # the raw model
    tracker.set_image_frame('cam', (640.0, 360.0), 1280.0)
    other = [Observation('/b', o.stamp_ns, o.uv_px, 'other_cam') for o in line('/b', range(8))]
    with caplog.at_level('WARNING'):
        for o, p in zip(line('/a', range(8)), other, strict=True):
            results = tracker.step([o, p])
    # The camera with a known frame gets the model, the other one the fallback (logged once).
    assert [r.source for r in results] == ['rnn_mdn', 'kalman_cv']
    assert sum("'other_cam'" in m for m in caplog.messages) == 1
    window = np.array([o.uv_px for o in line('/a', range(8))])[None]
    from uav_predict.predictors.base import ImageFrames

    alone = model.predict(window, ImageFrames(np.array([[640.0, 360.0]]), np.array([1280.0])))
    np.testing.assert_allclose(results[0].prediction.mean_px, alone.mean_px, rtol=1e-5,
                               atol=1e-4)
    # A default frame covers every camera without its own.
    tracker.set_image_frame(None, (320.0, 256.0), 640.0)
    assert tracker.image_frame('other_cam') == ((320.0, 256.0), 640.0)
    assert tracker.image_frame('cam') == ((640.0, 360.0), 1280.0)
    results = tracker.step([line('/a', range(8, 9))[0],
                            Observation('/b', 8 * FRAME_NS, np.array([1.0, 2.0]), 'other_cam')])
    assert [r.source for r in results] == ['rnn_mdn', 'rnn_mdn']
    with pytest.raises(UavPredictError, match='image size is needed'):
        tracker.set_image_frame('cam', (np.nan, 1.0), 640.0)


def test_observations_beyond_the_bound_are_rejected_and_counted(caplog):
    tracker = Tracker(TrackerConfig(), None, kalman())
    tracker.step(line('/a', range(3)))
    results = tracker.step([obs('/a', 3, 1e300, 200.0), obs('/b', 3, 5.0, -1e5 - 1),
                            obs('/c', 3, math.inf, 1.0), obs('/d', 3, math.nan, math.nan),
                            obs('/e', 3, 1e5, -1e5)])  # at the bound: kept
    assert [r.observation.key for r in results] == ['/e']
    assert set(tracker.live_tracks()) == {'/e'}
    assert tracker.stats.invalid_observations == 3  # 1e300, -1e5-1, inf; NaN is "not seen"
    assert tracker.stats.tracks_ended['invalid observation'] == 1  # /a had a track
    assert tracker.stats.dropped_predictions == 0
    assert 'beyond 100000 px' in caplog.text
    assert all(np.isfinite(r.prediction.mean_px).all() for r in results)


def test_observations_that_are_not_numbers_are_invalid():
    tracker = Tracker(TrackerConfig(), None, kalman())
    results = tracker.step([Observation('/a', FRAME_NS, 'x'),  # type: ignore[arg-type]
                            Observation('/b', FRAME_NS, [1.0, None]),  # type: ignore[arg-type]
                            Observation('/c', FRAME_NS, np.array([1.0, 2.0]))])
    assert [r.observation.key for r in results] == ['/c']
    assert tracker.stats.invalid_observations == 1  # 'x'; [1, None] is NaN: not seen


class _Unstable:
    """A real Kalman filter, except that it overflows (inf) for tracks far to the right."""

    name, min_observations, horizon = 'unstable', 1, 12

    def __init__(self) -> None:
        self.kalman = kalman()

    def predict(self, observed_px, frames=None):
        prediction = self.kalman.predict(observed_px)
        far = np.asarray(observed_px)[:, -1, 0] > 1000.0
        prediction.mean_px[far] = math.inf
        return prediction


def test_a_non_finite_fallback_forecast_is_dropped_not_published(caplog):
    tracker = Tracker(TrackerConfig(), None, _Unstable())  # type: ignore[arg-type]
    results = tracker.step([obs('/a', 1, 10.0, 10.0), obs('/b', 1, 2000.0, 10.0),
                            obs('/c', 1, 30.0, 10.0)])
    assert [r.observation.key for r in results] == ['/a', '/c']
    assert all(np.isfinite(r.prediction.mean_px).all() for r in results)
    assert tracker.stats.dropped_predictions == 1
    assert tracker.stats.predictions == 2
    assert 'non-finite forecast' in caplog.text


def test_a_raising_fallback_costs_only_the_bad_tracks_their_prediction():
    class Picky(_Unstable):
        def predict(self, observed_px, frames=None):
            if (np.asarray(observed_px)[:, -1, 0] > 1000.0).any():
                raise UavPredictError('too far')
            return self.kalman.predict(observed_px)

    tracker = Tracker(TrackerConfig(), None, Picky())  # type: ignore[arg-type]
    results = tracker.step([obs('/a', 1, 10.0, 10.0), obs('/b', 1, 2000.0, 10.0)])
    assert [r.observation.key for r in results] == ['/a']
    assert tracker.stats.dropped_predictions == 1


def test_the_tracker_reports_each_cameras_self_scoring_and_diagnostics_carry_it():
    from uav_predict.ros.predictor_diagnostics import (
        MAX_CAMERA_SCORES,
        DiagnosticsPeriod,
        camera_score_values,
    )

    model = small_model()
    tracker = Tracker(TrackerConfig(), model, kalman())
    assert tracker.camera_scores() == [] and camera_score_values(tracker) == []
    frames = 60
    for cam in range(MAX_CAMERA_SCORES + 1):  # camera k has 12 + 3 k forecasts matured
        for f in range(frames if cam == 0 else 8 + 12 + 3 * cam - 1):
            tracker.step([Observation(f'k{cam}', f * FRAME_NS, np.array([100.0 + 3 * f, 200.0]),
                                      f'cam{cam}')])
    scores = {s.camera: s for s in tracker.camera_scores()}
    assert scores['cam0'].forecasts == frames - 8 - 12 + 1
    assert [scores[f'cam{k}'].forecasts for k in range(1, 5)] == [3, 6, 9, 12]
    assert all(0 < v < 1 for v in scores['cam0'].fde_px.values())  # a straight line: small
    values = dict(camera_score_values(tracker))
    assert list(values) == [f'self-scoring cam{k}' for k in (0, 4, 3, 2)]  # the busiest
    assert values['self-scoring cam0'] == scores['cam0'].summary()
    _, report = DiagnosticsPeriod({'frames': 0, 'observations': 0, 'upstream': 0, 'invalid': 0,
                                   'shed': 0}).close(
        {'frames': 1, 'observations': 1, 'upstream': 0, 'invalid': 0, 'shed': 0},
        tracker, 'test model')
    assert dict(report)['self-scoring cam0'] == values['self-scoring cam0']
    off = Tracker(TrackerConfig(self_scoring=False), model, kalman())
    assert off.camera_scores() == []
