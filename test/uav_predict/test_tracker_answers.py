"""What the tracker answers: each forecast step reduced to at most ``answer_components``
Gaussians (``tracker.answer_components``), with the full mixture's mean and covariance, and
self-scoring unaffected (it scores the full mixtures)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from uav_common.errors import ConfigError
from uav_predict.model import MdnLstm, ModelConfig
from uav_predict.online import OnlinePredictor
from uav_predict.predictors.kalman import KalmanConfig, KalmanCV
from uav_predict.predictors.rnn_mdn import RnnMdnPredictor
from uav_predict.tracker import Tracker, TrackerConfig

FRAME_NS = 33_333_333


def _model(components: int = 4) -> RnnMdnPredictor:
    torch.manual_seed(3)
    config = ModelConfig(observed=4, horizon=6, embedding_size=8, hidden_size=8,
                         head_size=8, components=components)
    model = MdnLstm(config)
    with torch.no_grad():  # components that differ, so that merging them matters
        model.head[-1].weight.mul_(30.0)
    return RnnMdnPredictor(model, num_threads=1)


def _frames(count: int, tracks: int = 3) -> list[tuple[int, list[str], np.ndarray]]:
    rng = np.random.default_rng(0)
    start = rng.uniform(100, 400, (tracks, 2))
    velocity = rng.uniform(-3, 3, (tracks, 2))
    keys = [f'/det#{i}' for i in range(tracks)]
    return [(f, keys, start + f * velocity + rng.normal(0, 1.5, (tracks, 2)))
            for f in range(count)]


@pytest.mark.parametrize('self_scoring', [True, False])
def test_answers_are_reduced_with_the_full_mixtures_moments(self_scoring: bool) -> None:
    """The same frames into a tracker answering 2 components and one answering the full
    mixture: every model answer has 2 components, with the full one's mean and covariance
    at every step of every frame (so the reduction never fed back into self-scoring)."""
    model, kalman = _model(), KalmanCV(KalmanConfig(horizon=6))
    reduced = Tracker(TrackerConfig(self_scoring=self_scoring, answer_components=2), model,
                      kalman)
    full = Tracker(TrackerConfig(self_scoring=self_scoring, answer_components=0), model,
                   kalman)
    answered = 0
    for f, keys, uv in _frames(40):
        got = reduced.step_frame('/det', (f + 1) * FRAME_NS, 'cam', keys, uv)
        want = full.step_frame('/det', (f + 1) * FRAME_NS, 'cam', keys, uv)
        assert [(b.source, b.positions.tolist()) for b in got] == \
            [(b.source, b.positions.tolist()) for b in want]
        for a, b in zip(got, want, strict=True):
            if b.fallback:  # one Gaussian: as it is
                assert a.prediction is b.prediction or a.prediction.components == 1
                continue
            assert b.prediction.components == 4 + self_scoring
            assert a.prediction.components == 2
            np.testing.assert_allclose(a.prediction.point_px(), b.prediction.point_px(),
                                       rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(a.prediction.moment_matched_cov_px2(),
                                       b.prediction.moment_matched_cov_px2(), rtol=1e-9)
            answered += len(a)
    assert answered > 60
    assert reduced.camera_scores() == full.camera_scores()


def test_the_count_can_change_while_running() -> None:
    model, kalman = _model(), KalmanCV(KalmanConfig(horizon=6))
    tracker = Tracker(TrackerConfig(), model, kalman)
    counts = []
    for f, keys, uv in _frames(20):
        if f == 10:
            tracker.reconfigure(TrackerConfig(answer_components=1))
        batches = tracker.step_frame('/det', (f + 1) * FRAME_NS, 'cam', keys, uv)
        counts.append({b.prediction.components for b in batches if not b.fallback})
    # the default: the full mixture (the model's 4 and the filter), then 1
    assert counts[9] == {5} and counts[10] == {1}


@pytest.mark.parametrize('value', [-1, 101, 2.5, True, '3'])
def test_a_bad_count_is_refused_naming_the_field(value: object) -> None:
    with pytest.raises(ConfigError, match='answer_components'):
        TrackerConfig(answer_components=value)  # type: ignore[arg-type]


def test_the_python_api_answers_the_reduced_forecast() -> None:
    predictor = OnlinePredictor(_model(), KalmanCV(KalmanConfig(horizon=6)),
                                config=TrackerConfig(answer_components=2))
    made = {}
    for f, _, uv in _frames(12, tracks=2):
        made = predictor.step((f + 1) * FRAME_NS, {'a': uv[0], 'b': uv[1]})
    assert {key: forecast.mean_px.shape for key, forecast in made.items()} == \
        {'a': (6, 2, 2), 'b': (6, 2, 2)}
    assert all(forecast.source == 'rnn_mdn' for forecast in made.values())
