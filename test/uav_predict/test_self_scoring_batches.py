"""Self-scoring's work done in batches gives, to the bit, what one call at a time gives: the
answers made after the fact (combine_later, answers) those made at once (combine), the
recalibration's calls applied together those applied one by one, and the kernels' batched
forms their one-at-a-time forms."""

from __future__ import annotations

import numpy as np
import pytest

from uav_predict.predictors.base import Prediction
from uav_predict.predictors.kalman import KalmanConfig, KalmanCV
from uav_predict.self_scoring import later, recalibration
from uav_predict.self_scoring.config import SelfScoringConfig
from uav_predict.self_scoring.kernels import (
    discounted,
    discounted_together,
    hdr_draws,
    round_robin,
)
from uav_predict.self_scoring.online import SelfScoring
from uav_predict.self_scoring.recalibration import Recalibration

HORIZON = 12


class _TailedExperts:
    """Two experts, each the filter's forecast moved by an offset per step with a core
    (weight 0.8, half the filter's covariance) and a light, wide tail (0.2, forty times it):
    a model whose tails the recalibration and its region tests have to do with."""

    min_observations = 8
    horizon = HORIZON
    component_expert = np.array([0, 0, 1, 1])

    def __init__(self) -> None:
        self.kalman = KalmanCV(KalmanConfig(horizon=HORIZON))

    def predict(self, observed_px: np.ndarray) -> Prediction:
        base = self.kalman.predict(observed_px)
        steps = np.arange(1, HORIZON + 1)[None, :, None, None]
        means, covs, weights = [], [], []
        for offset in (0.5, -1.5):
            mean = base.mean_px + offset * steps * np.array([1.0, 0.3])
            means += [mean, mean]
            covs += [0.5 * base.cov_px2, 40.0 * base.cov_px2]
            weights += [0.4 * base.weight, 0.1 * base.weight]
        return Prediction(np.concatenate(means, axis=2), np.concatenate(covs, axis=2),
                          np.concatenate(weights, axis=2))


def _stream(rng: np.random.Generator, frames: int):
    """Per frame ``(track ids, cameras, indices, points)``: eight tracks on two cameras,
    jumpy labels, some missed frames, and tracks that end and are replaced by new ones."""
    count = 8
    start, velocity = rng.uniform(100, 500, (count, 2)), rng.uniform(-3, 3, (count, 2))
    ids, born = np.arange(count), np.zeros(count, dtype=np.int64)
    cameras = ['left'] * 5 + ['right'] * 3
    for f in range(frames):
        if f and f % 60 == 0:  # one track ends, a new one takes its place
            i = f // 60 % count
            ids[i], born[i] = ids.max() + 1, f
        uv = start + f * velocity + rng.normal(0, 0.7, (count, 2))
        uv += (rng.random((count, 1)) < 0.08) * rng.normal(0, 12, (count, 2))
        uv[rng.random(count) < 0.1] = np.nan
        yield ids.tolist(), cameras, (f - born).tolist(), uv, f


def _run(scoring: SelfScoring, frames: int, afterwards: bool) -> list[Prediction]:
    """The answers of every third frame (at once, or after the fact, the other frames then
    only recorded), replaying :func:`_stream` through ``scoring``."""
    model, kalman = _TailedExperts(), KalmanCV(KalmanConfig(horizon=HORIZON))
    history: dict[int, list[np.ndarray]] = {}
    answers: list[Prediction] = []
    previous: set[int] = set()
    for ids, cams, indices, uv, f in _stream(np.random.default_rng(3), frames):
        for gone in previous - set(ids):
            scoring.end_track(gone)
        previous = set(ids)
        scoring.observe(ids, cams, indices, uv)
        for i, point in zip(ids, uv, strict=True):
            history.setdefault(i, []).append(point)
        ready = [b for b, i in enumerate(ids) if len(history[i]) >= 8
                 and np.isfinite(np.stack(history[i][-8:])).all()]
        if not ready:
            continue
        window = np.stack([np.stack(history[ids[b]][-8:]) for b in ready])
        bank, context = scoring.classical.forecasts(window, kalman.predict(window))
        args = ([ids[b] for b in ready], [cams[b] for b in ready], [indices[b] for b in ready],
                model.predict(window), bank, context)
        if not afterwards:
            made = scoring.combine(*args)
            if f % 3 == 0:
                answers.append(made)
        elif f % 3 == 0:
            scoring.combine_later(*args)
        else:
            scoring.record(*args)
    return answers + (scoring.answers() if afterwards else [])


@pytest.mark.parametrize('small_batches', [False, True])
def test_answers_made_afterwards_equal_the_ones_made_at_once(
        small_batches: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """A replay that records every frame and asks for some answers at the end gets, to the
    bit, the answers of one that combines every frame, and the same state afterwards; also
    when the batches are cut short (the queues' bounds)."""
    if small_batches:
        monkeypatch.setattr(later, 'MAX_QUEUED', 5)
        monkeypatch.setattr(recalibration, 'MAX_PENDING', 3)
    at_once, afterwards = (SelfScoring(HORIZON, SelfScoringConfig(), np.array([0, 0, 1, 1]))
                           for _ in range(2))
    expected, made = _run(at_once, 240, False), _run(afterwards, 240, True)
    assert len(expected) == len(made) > 40
    for a, b in zip(expected, made, strict=True):
        for field in ('mean_px', 'cov_px2', 'weight'):
            assert getattr(a, field).tobytes() == getattr(b, field).tobytes()
    assert at_once.camera_scores() == afterwards.camera_scores()
    for cams in (['left'] * 4, ['right'] * 4):
        context = np.arange(4)
        assert (at_once.scales(cams, context).tobytes()
                == afterwards.scales(cams, context).tobytes())
        assert (at_once.tail_factors(cams, context).tobytes()
                == afterwards.tail_factors(cams, context).tobytes())
    assert (at_once.scales(['left'])[0] != 1.0).any()  # (calibrated: the test did something)


def _calls(rng: np.random.Generator, count: int):
    """Random :meth:`Recalibration.score` calls: blends with wide tails, two cameras of two
    calibration units each, several steps of one unit and step in some calls."""
    for c in range(count):
        D = int(rng.integers(1, 30))
        K = 5 if c < count // 2 else 6  # (a run of another component count)
        mean = rng.normal(0, 3, (D, K, 2))
        root = rng.normal(0, 1, (D, K, 2, 2))
        cov = root @ np.swapaxes(root, -1, -2) + 0.2 * np.eye(2)
        cov[:, K // 2:] *= 30.0
        weight = rng.dirichlet(np.ones(K), D)
        truth = mean[:, 0] + rng.normal(0, 2.5, (D, 2))
        unit = rng.integers(0, 4, D)
        yield (truth, mean, cov, weight, K - 1, rng.integers(0, HORIZON, D), unit, unit // 2)


def test_the_recalibration_applied_in_batches_equals_one_call_at_a_time() -> None:
    """The tables read after each call, or marked after each call and read at the end: the
    same, to the bit, and so is the state after all of them."""
    config = SelfScoringConfig(min_calibration=3, hdr_per_call=3)
    one, batched = (Recalibration(HORIZON, config, 0.99) for _ in range(2))
    for r in (one, batched):
        for _ in range(4):
            r.add_camera()
    cams = np.arange(4)
    expected, marks = [], []
    for call in _calls(np.random.default_rng(4), 120):
        one.score(*call)
        expected.append((one.tail_factors(cams), one.scales(cams)))
        batched.score(*call)
        marks.append(batched.mark(cams))
    for (tails, scales), handle in zip(expected, marks, strict=True):
        got = batched.marked(handle)
        assert got[0].tobytes() == tails.tobytes() and got[1].tobytes() == scales.tobytes()
    assert batched.scales(cams).tobytes() == one.scales(cams).tobytes()
    assert (one.scales(cams)[..., 2] != one.scales(cams)[..., 0]).any()  # (tails moved)


def test_draws_of_many_turns_are_each_turns_draws() -> None:
    turns = np.arange(1, 3000)
    many = hdr_draws(turns)
    assert many.shape == (turns.size, 8, 2)
    assert all(many[i].tobytes() == hdr_draws(int(t)).tobytes() for i, t in enumerate(turns))


@pytest.mark.parametrize('size', [7, 64, 65, 300])
def test_one_groups_turns_go_round_it(size: int) -> None:
    """One group's items (few, or many) taken ``budget`` at a time, in turn."""
    turn = np.zeros(3, dtype=np.int64)
    group = np.full(size, 2)
    seen = []
    for _ in range(size):
        kept, turn = round_robin(group, 5, turn)
        assert kept.tolist() == sorted(kept.tolist()) and kept.size == 5
        seen += kept.tolist()
    assert sorted(seen) == sorted(list(range(size)) * 5)


@pytest.mark.parametrize('size', [9, 40, 500])
def test_sums_together_equal_each_on_its_own(size: int) -> None:
    rng = np.random.default_rng(size)
    for trial in range(20):
        groups = rng.integers(0, 1 + trial % 4, size)
        values = [rng.standard_normal((size, 2)), rng.standard_normal((size, 5)),
                  rng.standard_normal(size)]
        states = [rng.standard_normal((4, 2)), rng.standard_normal((4, 5)),
                  rng.standard_normal(4)]
        apart = [s.copy() for s in states]
        for v, s in zip(values, apart, strict=True):
            discounted(v, groups, 4, 0.97, s)
        discounted_together(list(zip(values, states, strict=True)), groups, 4, 0.97)
        assert all(a.tobytes() == b.tobytes() for a, b in zip(apart, states, strict=True))
