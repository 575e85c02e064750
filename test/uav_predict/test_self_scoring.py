"""Self-scoring: the weight goes to whichever expert has been right, causally; the covariance
scale follows the realised errors; the offline replay equals the online tracker.

The mechanics of model against filter are tested with the filter alone on the classical side
and one context (:func:`_filter_only`); the classical bank and contexts in
test_classical_experts.py. The offline-online equality runs the defaults."""

from __future__ import annotations

import numpy as np
import pytest

from uav_common.errors import ConfigError
from uav_predict.data.misses import Misses
from uav_predict.data.windows import cut_windows
from uav_predict.errors import UavPredictError
from uav_predict.predictors.base import Prediction, stack_predictions
from uav_predict.predictors.kalman import KalmanConfig, KalmanCV
from uav_predict.self_scoring.config import SelfScoringConfig
from uav_predict.self_scoring.kernels import core_distance, discounted, round_robin
from uav_predict.self_scoring.offline import SelfScoredModel
from uav_predict.self_scoring.offline import self_scored_windows as _replayed
from uav_predict.self_scoring.online import SelfScoring
from uav_predict.self_scoring.recalibration import CHI2_2SIGMA, Recalibration
from uav_predict.self_scoring.report import self_score_line
from uav_predict.tracker import Observation, Tracker, TrackerConfig

#: The tracker answering with the full mixtures (the tests that read components by place).
FULL = TrackerConfig(answer_components=0)

HORIZON = 12


def _filter_only(**fields) -> SelfScoringConfig:
    """Settings with the filter alone on the classical side, one context per camera."""
    return SelfScoringConfig.filter_alone(**fields)


def self_scored_windows(*args, config: SelfScoringConfig | None = None, **kwargs) -> Prediction:
    """:func:`uav_predict.self_scoring.offline.self_scored_windows`, under
    :func:`_filter_only` settings unless others are given."""
    return _replayed(*args, config=config or _filter_only(), **kwargs)


class Shifted:
    """The Kalman filter's forecast moved by a fixed offset per step: a model that is wrong
    (``offset_px`` > 0) or, on tracks that drift by that offset, right where the filter is not.
    Its covariance is ``cov_scale`` times the filter's."""

    name = 'shifted'
    min_observations = 8
    horizon = HORIZON
    reads_gaps = True  # as the filter it moves

    def __init__(self, offset_px: float, cov_scale: float = 1.0) -> None:
        self.kalman = KalmanCV(KalmanConfig(horizon=HORIZON))
        self.offset_px = offset_px
        self.cov_scale = cov_scale

    def predict(self, observed_px, frames=None):
        base = self.kalman.predict(observed_px)
        steps = np.arange(1, HORIZON + 1)[None, :, None, None]
        mean = base.mean_px + self.offset_px * steps * np.array([1.0, 0.0])
        return Prediction(mean, base.cov_px2 * self.cov_scale, base.weight)


def _tracks(count: int, frames: int, rng: np.random.Generator, *, noise_px: float = 1.0,
            drift_px: float = 0.0) -> list[np.ndarray]:
    """Constant-velocity tracks with white label noise; ``drift_px``: a constant acceleration
    along u that makes the true future run ahead of the filter."""
    out = []
    for _ in range(count):
        t = np.arange(frames, dtype=float)
        start = rng.uniform(100, 500, 2)
        velocity = rng.uniform(-3, 3, 2)
        track = start + t[:, None] * velocity + noise_px * rng.standard_normal((frames, 2))
        track[:, 0] += 0.5 * drift_px * t ** 2
        out.append(track)
    return out


def _fde_at_12(prediction: Prediction, future_px: np.ndarray) -> float:
    return float(np.linalg.norm(prediction.point_px()[:, -1] - future_px[:, -1], axis=-1).mean())


def test_the_weight_goes_to_the_expert_that_is_right() -> None:
    rng = np.random.default_rng(0)
    kalman = KalmanCV(KalmanConfig(horizon=HORIZON))
    for model, tracks, winner in (
            (Shifted(1.0), _tracks(6, 200, rng), 'filter'),  # the model is biased
            (Shifted(0.0), _tracks(6, 200, rng), 'equal'),
    ):
        windows = cut_windows(tracks)
        gated = self_scored_windows(tracks, windows, model, kalman)
        filter_weight = gated.weight[:, 0, -1]  # [W] the filter's component
        late = filter_weight[len(windows) // 2:]
        if winner == 'filter':
            assert late.min() > 0.99
            fde = _fde_at_12(gated, windows.future_px)
            assert fde == pytest.approx(_fde_at_12(kalman.predict(windows.observed_px),
                                                   windows.future_px), rel=0.02)
        else:
            assert 0.05 < np.median(late) < 0.95  # no evidence either way: a blend


def test_a_model_that_is_right_where_the_filter_lags_takes_over() -> None:
    rng = np.random.default_rng(1)
    kalman = KalmanCV(KalmanConfig(horizon=HORIZON))
    # tracks accelerate by 0.3 px/frame²: the truth at step k runs about 0.15 k² px ahead
    tracks = _tracks(6, 200, rng, drift_px=0.3)
    model = Shifted(0.3 * 6.5)  # roughly the mean lead over the 12 steps
    windows = cut_windows(tracks)
    gated = self_scored_windows(tracks, windows, model, kalman)
    assert gated.weight[len(windows) // 2:, 0, :-1].sum(axis=-1).min() > 0.99
    assert _fde_at_12(gated, windows.future_px) < 0.9 * _fde_at_12(
        kalman.predict(windows.observed_px), windows.future_px)


def test_forecasts_are_causal() -> None:
    rng = np.random.default_rng(2)
    kalman = KalmanCV(KalmanConfig(horizon=HORIZON))
    tracks = _tracks(2, 120, rng)
    windows = cut_windows(tracks)
    before = self_scored_windows(tracks, windows, Shifted(0.5), kalman)
    changed = [tracks[0], tracks[1].copy()]
    changed[1][90:] += 50.0  # a different future of the second track only
    after = self_scored_windows(changed, cut_windows(changed), Shifted(0.5), kalman)
    made_before = (windows.sequence == 'track_0') | (windows.start_frame + 7 < 90)
    np.testing.assert_array_equal(before.mean_px[made_before], after.mean_px[made_before])
    np.testing.assert_array_equal(before.cov_px2[made_before], after.cov_px2[made_before])
    assert not np.array_equal(before.weight, after.weight)


def test_covariances_too_wide_are_shrunk_to_calibration() -> None:
    rng = np.random.default_rng(3)
    kalman = KalmanCV(KalmanConfig(horizon=HORIZON))
    tracks = _tracks(16, 400, rng)
    windows = cut_windows(tracks)
    model = Shifted(0.0, cov_scale=1.0)
    # the filter's covariances are far too wide on these tracks (1 px white label noise on
    # exact constant velocity), and three times more here: without recalibration every true
    # point is inside the 2σ region, with it about the nominal 95.45 %
    for config, inside_low, inside_high in ((_filter_only(recalibrate=False), 0.99, 1.0),
                                            (_filter_only(), 0.92, 0.985)):
        wide = KalmanCV(KalmanConfig(horizon=HORIZON))
        gated = self_scored_windows(tracks, windows, _Widened(model, 3.0),
                                    _Widened(wide, 3.0), config=config)
        late = slice(2 * len(windows) // 3, None)
        diff = windows.future_px[late, -1] - gated.point_px()[late, -1]
        cov = gated.moment_matched_cov_px2()[late, -1]
        d2 = np.einsum('wi,wij,wj->w', diff, np.linalg.inv(cov), diff)
        inside = float((d2 <= CHI2_2SIGMA).mean())
        assert inside_low <= inside <= inside_high, (config.recalibrate, inside)
    del kalman


class _Widened:
    """``inner`` with every covariance multiplied by ``factor``."""

    def __init__(self, inner, factor: float) -> None:
        self.inner, self.factor = inner, factor
        self.name, self.horizon = inner.name, inner.horizon
        self.min_observations = inner.min_observations

    def predict(self, observed_px, frames=None):
        made = self.inner.predict(observed_px)
        return Prediction(made.mean_px, made.cov_px2 * self.factor, made.weight)


@pytest.mark.parametrize('seed', [6, 7, 8])
def test_two_near_equal_experts_give_a_steady_blend_better_than_either(seed: int) -> None:
    rng = np.random.default_rng(seed)
    tracks = _tracks(6, 300, rng, noise_px=2.0)
    windows = cut_windows(tracks)
    # one expert leads the truth as much as the other lags it: the even blend is right, and
    # the evidence is all noise. Weights that follow it at full sharpness flip between the
    # two (about as wrong as either); the gentler point blend stays near the middle
    ahead, behind = Shifted(0.5), Shifted(-0.5)
    best_single = min(_fde_at_12(e.predict(windows.observed_px), windows.future_px)
                      for e in (ahead, behind))
    fdes = {}
    for name, config in (('gentle', _filter_only()),
                         ('sharp', _filter_only(point_sharpness=1.0))):
        gated = self_scored_windows(tracks, windows, ahead, behind, config=config)
        fdes[name] = _fde_at_12(gated, windows.future_px)
    assert fdes['gentle'] < 0.95 * best_single < fdes['sharp'], (fdes, best_single)


def test_each_expert_is_calibrated_on_its_own_whatever_its_weight() -> None:
    rng = np.random.default_rng(5)
    kalman = KalmanCV(KalmanConfig(horizon=HORIZON))
    tracks = _tracks(16, 400, rng)
    windows = cut_windows(tracks)
    # the same point forecasts, so the two stay blended; the model's regions ten times too
    # wide, the filter's as they are: each is scaled to the truths on its own (a joint
    # calibration of the blend's nearest component would follow the wide one alone)
    gated = self_scored_windows(tracks, windows, _Widened(Shifted(0.0), 10.0), kalman)
    late = slice(2 * len(windows) // 3, None)
    assert 0.2 < np.median(gated.weight[late, -1, -1]) < 0.8  # still a blend
    for component in (0, 1):  # the model's, then the filter's
        diff = windows.future_px[late, -1] - gated.mean_px[late, -1, component]
        cov = gated.cov_px2[late, -1, component]
        d2 = np.einsum('wi,wij,wj->w', diff, np.linalg.inv(cov), diff)
        inside = float((d2 <= CHI2_2SIGMA).mean())
        assert 0.92 <= inside <= 0.985, (component, inside)


@pytest.mark.parametrize(('experts', 'misses'), [(1, None), (3, None), (1, Misses(0.3, 3.0)),
                                                 (3, Misses(0.2))])
def test_offline_replay_equals_the_online_tracker(experts: int, misses: Misses | None) -> None:
    rng = np.random.default_rng(4)
    model = Shifted(0.4) if experts == 1 else Experts(0.4, -0.2, 0.1)
    kalman = KalmanCV(KalmanConfig(horizon=HORIZON))
    tracks = _tracks(3, 90, rng)
    tracks[1][40:54] = np.nan  # a gap longer than max_coast_frames ends a track
    tracks[2][30:33] = np.nan  # a short one is coasted through
    windows = cut_windows(tracks)
    made_offline = SelfScoredModel(model, kalman).predict_windows(tracks, windows, None, misses)
    offline = made_offline.prediction
    tracker = Tracker(TrackerConfig(), model, kalman)
    made = {}
    stamp = 0
    for i, track in enumerate(tracks):
        stamp += 10**10  # a new sequence: a new track
        fed = track if misses is None else misses.apply(f'track_{i}', track)
        for frame, uv in enumerate(fed):
            stamp += 40_000_000
            for result in tracker.step([Observation('k', stamp, uv, 'camera_optical_frame')]):
                made[(f'track_{i}', frame)] = result
    online = [made[(str(n), int(s) + 7)] for n, s in zip(windows.sequence, windows.start_frame,
                                                         strict=True)]
    if misses is not None:  # some windows end in a missed frame: coasting forecasts
        assert 0 < sum(r.coast > 0 for r in online) < len(online)
    assert [r.source == model.name for r in online] == made_offline.from_model.tolist()
    for field in ('mean_px', 'cov_px2', 'weight'):
        np.testing.assert_allclose(
            stack_predictions([r.prediction for r in online]).__getattribute__(field),
            getattr(offline, field), rtol=1e-9, atol=1e-9)


def test_several_observations_of_a_track_in_one_batch_equal_one_by_one() -> None:
    rng = np.random.default_rng(5)
    model = Shifted(0.4)
    kalman = KalmanCV(KalmanConfig(horizon=HORIZON))
    track = _tracks(1, 60, rng)[0]
    results = []
    for batched in (False, True):
        tracker = Tracker(TrackerConfig(), model, kalman)
        observations = [Observation('k', (f + 1) * 40_000_000, uv, 'cam')
                        for f, uv in enumerate(track)]
        if batched:  # three frames per step, as under a backlog
            made = [r for i in range(0, len(observations), 3)
                    for r in tracker.step(observations[i:i + 3])]
        else:
            made = [r for o in observations for r in tracker.step([o])]
        results.append(np.concatenate([r.prediction.point_px() for r in made]))
    np.testing.assert_allclose(results[0], results[1], rtol=1e-9, atol=1e-9)


def test_discounted_closed_form_equals_the_recursion() -> None:
    rng = np.random.default_rng(6)
    for trial in range(60):
        count = int(rng.integers(1, 4))
        groups = rng.integers(0, count, int(rng.integers(1, 300 if trial % 10 == 0 else 30)))
        if trial % 2:  # sorted groups, with and without saying so
            groups = np.sort(groups)
        values = rng.standard_normal(groups.size)
        state = rng.standard_normal(count)
        expected = state.copy()
        for g, v in zip(groups, values, strict=True):
            expected[g] = 0.9 * expected[g] + v
        ordered = state.copy()
        discounted(values, groups, count, 0.9, state)
        np.testing.assert_allclose(state, expected)
        if trial % 2:
            discounted(values, groups, count, 0.9, ordered, ordered=True)
            np.testing.assert_allclose(ordered, expected)
        # several columns at once, into a view of a wider state (as the camera's evidence)
        columns = rng.standard_normal((groups.size, 3))
        wide = rng.standard_normal((count, 5))
        expected_wide = wide.copy()
        for g, row in zip(groups, columns, strict=True):
            expected_wide[g, :3] = 0.9 * expected_wide[g, :3] + row
        discounted(columns, groups, count, 0.9, wide[:, :3], ordered=bool(trial % 2))
        np.testing.assert_allclose(wide, expected_wide)


def test_core_distance_posterior_equals_the_log_space_one_far_from_every_component() -> None:
    """The tail responsibility, computed without logs, equals scipy's logsumexp form, for
    truths near and hundreds of sigma away from every component, with weightless ones."""
    from scipy.special import logsumexp

    rng = np.random.default_rng(8)
    D, K = 400, 7
    for scale in (0.1, 1.0, 100.0, 1e4):
        truth = rng.normal(size=(D, 2)) * scale
        mean = rng.normal(size=(D, K, 2))
        root = rng.normal(size=(D, K, 2, 2)) * rng.uniform(0.01, 10, (D, K, 1, 1))
        cov = root @ root.transpose(0, 1, 3, 2) + 1e-4 * np.eye(2)
        weight = rng.random((D, K)) ** 4
        weight[:, 2] = 0.0
        weight /= weight.sum(axis=1, keepdims=True)
        d2, outside, core, each = core_distance(truth, mean, cov, weight)
        diff = truth[:, None] - mean
        exact = np.einsum('dki,dkij,dkj->dk', diff, np.linalg.inv(cov), diff)
        with np.errstate(divide='ignore'):
            log_density = (np.log(weight) - 0.5 * exact
                           - 0.5 * np.log(np.linalg.det(cov)))
        log_post = log_density - logsumexp(log_density, axis=1, keepdims=True)
        np.testing.assert_allclose(outside, np.where(core, 0.0, np.exp(log_post)).sum(axis=1),
                                   rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(d2, np.where(core, exact, np.inf).min(axis=1), rtol=1e-9)
        np.testing.assert_allclose(each, exact, rtol=1e-9)


def test_evidence_starts_even_and_tracks_end_cleanly() -> None:
    scoring = SelfScoring(HORIZON, _filter_only())
    assert scoring.model_weights([1], ['cam']) == pytest.approx([0.5])
    scoring.end_track(1)  # unknown: nothing happens
    for rows in range(40):  # more tracks than the first capacity
        kalman = KalmanCV(KalmanConfig(horizon=HORIZON)).predict(np.zeros((1, 8, 2)))
        scoring.combine([rows], ['cam'], [7], kalman, kalman)
    assert len(scoring._row_of) == 40


@pytest.mark.parametrize('field, value', [('camera_half_life', 0), ('sharpness', -1.0),
                                          ('prior', float('nan')), ('recalibrate', 1),
                                          ('min_calibration', 0), ('scale_bounds', (2.0, 4.0)),
                                          ('calibration_per_call', 0), ('hdr_per_call', 1.5),
                                          ('eps_px', True), ('classical', ['linear']),
                                          ('classical', ('linear', 'linear')),
                                          ('context_edges', (3.0, 1.0)),
                                          ('context_edges', (1.0, float('inf'))),
                                          ('classical_sharpness', 0)])
def test_invalid_settings_are_refused(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field):
        SelfScoringConfig(**{field: value})


class _WithTail:
    """The filter plus a light, wide component (weight 0.1, 100 times its covariance, same
    mean): a model that expects label jumps."""

    name, min_observations, horizon = 'tailed', 8, HORIZON

    def __init__(self) -> None:
        self.kalman = KalmanCV(KalmanConfig(horizon=HORIZON))

    def predict(self, observed_px, frames=None):
        base = self.kalman.predict(observed_px)
        mean = np.concatenate([base.mean_px, base.mean_px], axis=2)
        cov = np.concatenate([base.cov_px2, 100.0 * base.cov_px2], axis=2)
        weight = np.concatenate([0.9 * base.weight, 0.1 * base.weight], axis=2)
        return Prediction(mean, cov, weight)


def test_tails_that_never_happen_fade_and_the_point_forecast_stays() -> None:
    rng = np.random.default_rng(7)
    tracks = _tracks(8, 300, rng)
    windows = cut_windows(tracks)
    kalman = KalmanCV(KalmanConfig(horizon=HORIZON))
    model = _WithTail()
    late = slice(len(windows) // 2, None)
    fixed = self_scored_windows(tracks, windows, model, kalman,
                                config=_filter_only(recalibrate=False))
    calibrated = self_scored_windows(tracks, windows, model, kalman)
    assert fixed.weight[late, -1, 1].min() > 0.04  # the tail's share of the model's weight
    assert calibrated.weight[late, -1, 1].max() < 0.005
    np.testing.assert_allclose(calibrated.point_px(), fixed.point_px(), atol=1e-9)


def test_ever_new_camera_names_share_one_pool_beyond_the_limit() -> None:
    from uav_predict.self_scoring.online import MAX_CAMERAS

    scoring = SelfScoring(HORIZON, _filter_only())
    forecast = KalmanCV(KalmanConfig(horizon=HORIZON)).predict(np.zeros((1, 8, 2)))
    for i in range(MAX_CAMERAS + 50):
        scoring.combine([i], [f'camera {i}'], [7], forecast, forecast)
        scoring.end_track(i)
    assert len(scoring._camera_index) == MAX_CAMERAS + 1
    assert len(scoring._cam_evidence) == MAX_CAMERAS + 1


class Experts:
    """Several :class:`Shifted` models as one predictor whose components are grouped into
    experts (as :class:`uav_predict.predictors.rnn_mdn.EnsemblePredictor` groups members)."""

    name = 'experts'
    min_observations = 8
    horizon = HORIZON
    reads_gaps = True

    def __init__(self, *offsets_px: float) -> None:
        self.parts = [Shifted(o) for o in offsets_px]
        self.component_expert = np.arange(len(offsets_px))

    def predict(self, observed_px, frames=None):
        parts = [p.predict(observed_px) for p in self.parts]
        share = 1.0 / len(parts)
        return Prediction(np.concatenate([p.mean_px for p in parts], axis=2),
                          np.concatenate([p.cov_px2 for p in parts], axis=2),
                          np.concatenate([p.weight * share for p in parts], axis=2))


def test_among_several_experts_the_weight_goes_to_the_one_that_is_right() -> None:
    rng = np.random.default_rng(5)
    kalman = KalmanCV(KalmanConfig(horizon=HORIZON))
    tracks = _tracks(6, 200, rng, drift_px=0.3)  # the truth runs ahead of the filter
    model = Experts(-2.0, 0.3 * 6.5, 4.0)  # expert 1 is right, 0 and 2 are off
    windows = cut_windows(tracks)
    gated = self_scored_windows(tracks, windows, model, kalman)
    late = gated.weight[len(windows) // 2:, 0]  # [W, 3 + 1] at the first step
    assert late[:, 1].min() > 0.95
    assert _fde_at_12(gated, windows.future_px) < 0.9 * _fde_at_12(
        kalman.predict(windows.observed_px), windows.future_px)
    # each expert's components are renormalised within it: the weights still sum to one
    np.testing.assert_allclose(gated.weight.sum(axis=-1), 1.0)


def test_one_expert_given_explicitly_equals_the_model_as_one_expert() -> None:
    rng = np.random.default_rng(6)
    kalman = KalmanCV(KalmanConfig(horizon=HORIZON))
    tracks = _tracks(3, 150, rng, drift_px=0.1)
    windows = cut_windows(tracks)
    model = Shifted(0.4)
    plain = self_scored_windows(tracks, windows, model, kalman)
    model.component_expert = np.zeros(1, dtype=np.int64)
    grouped = self_scored_windows(tracks, windows, model, kalman)
    np.testing.assert_allclose(grouped.mean_px, plain.mean_px, rtol=0, atol=1e-9)
    np.testing.assert_allclose(grouped.weight, plain.weight, rtol=0, atol=1e-12)
    np.testing.assert_allclose(grouped.cov_px2, plain.cov_px2, rtol=1e-12)


def test_a_saturated_model_weight_leaves_the_filter_weight_zero_not_negative() -> None:
    """Noise-free tracks that run ahead of the filter, three experts near right: the
    model's weight saturates to 1 in floating point. The experts' weights must not sum to
    1 + 1 ulp with the filter's at -2e-16 (a negative weight makes the NLL nan)."""
    rng = np.random.default_rng(10)
    kalman = KalmanCV(KalmanConfig(horizon=HORIZON))
    tracks = _tracks(2, 600, rng, noise_px=0.0, drift_px=0.3)
    windows = cut_windows(tracks)
    model = Experts(1.9, 1.95, 2.0)  # three experts, each nearly right
    gated = self_scored_windows(tracks, windows, model, kalman, tracker=FULL)
    assert gated.weight[:, :, -1].min() == 0.0  # saturated: the filter has no weight left
    assert gated.weight.min() >= 0.0
    np.testing.assert_allclose(gated.weight.sum(axis=-1), 1.0)


def test_experts_in_runs_or_interleaved_give_the_same_forecasts() -> None:
    """Each expert's components in one run or interleaved: the same forecasts, component
    for component."""
    rng = np.random.default_rng(9)
    kalman = KalmanCV(KalmanConfig(horizon=HORIZON))
    tracks = _tracks(4, 150, rng, drift_px=0.3)
    windows = cut_windows(tracks)
    runs = Experts(-2.0, 1.0, 2.0, 4.0)
    runs.component_expert = np.array([0, 0, 1, 1])
    mixed = Experts(-2.0, 2.0, 1.0, 4.0)
    mixed.component_expert = np.array([0, 1, 0, 1])
    a = self_scored_windows(tracks, windows, runs, kalman, tracker=FULL)
    b = self_scored_windows(tracks, windows, mixed, kalman, tracker=FULL)
    order = [0, 2, 1, 3, 4]  # mixed's components in the runs' order, then the filter's
    np.testing.assert_allclose(b.mean_px[:, :, order], a.mean_px, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.weight[:, :, order], a.weight, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.cov_px2[:, :, order], a.cov_px2, rtol=1e-9)


@pytest.mark.parametrize('groups', [[1, 1], [0, 2], [[0, 1]]])
def test_experts_must_be_numbered_from_zero(groups: list) -> None:
    with pytest.raises(UavPredictError, match='component_expert'):
        SelfScoring(HORIZON, component_expert=np.array(groups))


def test_one_name_per_expert() -> None:
    with pytest.raises(UavPredictError, match='3 expert names for 2 experts'):
        SelfScoring(HORIZON, component_expert=np.array([0, 1]), expert_names=['a', 'b', 'c'])


def _lockstep(tracks: list[np.ndarray], model, kalman, config: SelfScoringConfig
              ) -> tuple[SelfScoring, list[tuple[np.ndarray, Prediction]]]:
    """All tracks on one camera at once, one call per frame (as a multi-target node sees
    them): ``(the scoring, per frame from the 8th on (frame index, its forecasts))``."""
    scoring = SelfScoring(HORIZON, config)
    ids, cams = list(range(len(tracks))), ['cam'] * len(tracks)
    stacked = np.stack(tracks)  # [B, F, 2]
    out = []
    for f in range(stacked.shape[1]):
        scoring.observe(ids, cams, [f] * len(ids), stacked[:, f])
        if f >= 7:
            window = stacked[:, f - 7:f + 1]
            out.append((f, scoring.combine(ids, cams, [f] * len(ids), model.predict(window),
                                           kalman.predict(window))))
    return scoring, out


def test_calibration_within_its_budget_per_call_scores_every_track() -> None:
    rng = np.random.default_rng(11)
    tracks = _tracks(6, 80, rng)
    model, kalman = _Widened(Shifted(0.2), 3.0), KalmanCV(KalmanConfig(horizon=HORIZON))
    runs = [_lockstep(tracks, model, kalman, _filter_only(calibration_per_call=budget))[1]
            for budget in (6, 10**9)]
    for (_, a), (_, b) in zip(*runs, strict=True):
        for field in ('mean_px', 'cov_px2', 'weight'):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))


def test_many_tracks_on_one_camera_take_turns_and_calibrate_alike() -> None:
    from uav_predict.metrics import hdr_inside

    rng = np.random.default_rng(12)
    tracks = _tracks(40, 400, rng)
    model, kalman = _Widened(Shifted(0.0), 3.0), _Widened(KalmanCV(KalmanConfig(horizon=HORIZON)),
                                                          3.0)
    covered = {}
    for name, config in (('budgets', _filter_only()),  # 16 and 2 of 40 tracks per call
                         ('all', _filter_only(calibration_per_call=10**9,
                                                   hdr_per_call=10**9))):
        scoring, made = _lockstep(tracks, model, kalman, config)
        late = [(f, p) for f, p in made if f >= 300 and f + HORIZON < 400]
        truth = np.concatenate([np.stack(tracks)[:, f + HORIZON] for f, _ in late])
        inside = hdr_inside(np.concatenate([p.mean_px[:, -1] for _, p in late]),
                            np.concatenate([p.cov_px2[:, -1] for _, p in late]),
                            np.concatenate([p.weight[:, -1] for _, p in late]), truth, [0.9545])
        covered[name] = float(inside.mean())
        assert scoring.scales(['cam'])[0, -1].max() < 0.05  # far too wide: shrunk
    assert 0.92 <= covered['budgets'] <= 0.985, covered
    assert abs(covered['budgets'] - covered['all']) < 0.03, covered


def test_calibration_turns_go_round_the_tracks() -> None:
    turn = np.zeros((1, HORIZON), dtype=np.int64)
    group = np.zeros(5, dtype=np.int64)  # five tracks' steps of one camera and step
    turns = []
    for _ in range(5):
        kept, turn = round_robin(group, 2, turn)
        turns.append(kept.tolist())
    assert turns == [[0, 1], [2, 3], [0, 4], [1, 2], [3, 4]]
    kept, after = round_robin(np.array([0, 0, 1]), 2, turn)  # within the budget: all of them
    assert kept.tolist() == [0, 1, 2] and after is turn


class _NarrowWithTail:
    """The filter's forecast with ``core`` times its covariance, plus a light, wide
    component (weight 0.1, 100 times that): a model that expects label jumps."""

    name, min_observations, horizon = 'narrow_tailed', 8, HORIZON

    def __init__(self, core: float) -> None:
        self.kalman = KalmanCV(KalmanConfig(horizon=HORIZON))
        self.core = core

    def predict(self, observed_px, frames=None):
        base = self.kalman.predict(observed_px)
        cov = self.core * base.cov_px2
        return Prediction(np.concatenate([base.mean_px, base.mean_px], axis=2),
                          np.concatenate([cov, 100.0 * cov], axis=2),
                          np.concatenate([0.9 * base.weight, 0.1 * base.weight], axis=2))


def _hdr_coverage_late(made: Prediction, windows) -> float:
    from uav_predict.metrics import hdr_inside

    late = np.arange(len(windows)) >= len(windows) // 2
    return float(hdr_inside(made.mean_px[late, -1], made.cov_px2[late, -1],
                            made.weight[late, -1], windows.future_px[late, -1],
                            [0.9545], samples=2000)[:, 0].mean())


def test_the_blends_highest_density_region_is_calibrated_where_tails_happen(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Labels that jump now and then (one point in ten, 6 px) and a model with a tail that
    expects jumps much wider: each expert calibrated on its own, and the tail's weight on how
    often truths come from it, leave the blend's 2σ highest-density region holding nearly
    every truth; its own calibration brings it to about 2σ."""
    rng = np.random.default_rng(13)
    tracks = _tracks(12, 400, rng, noise_px=0.5)
    for track in tracks:
        jumps = rng.random(len(track)) < 0.1
        angle = rng.uniform(0, 2 * np.pi, jumps.sum())
        track[jumps] += 6.0 * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    windows = cut_windows(tracks)
    kalman = KalmanCV(KalmanConfig(horizon=HORIZON))
    calibrated = _hdr_coverage_late(
        self_scored_windows(tracks, windows, _NarrowWithTail(0.05), kalman), windows)
    monkeypatch.setattr(Recalibration, '_score_blend', lambda *args: None)
    pieces_only = _hdr_coverage_late(
        self_scored_windows(tracks, windows, _NarrowWithTail(0.05), kalman), windows)
    assert pieces_only > 0.98, pieces_only
    assert 0.935 <= calibrated <= 0.97, calibrated


def test_the_region_test_matches_the_evaluations_monte_carlo() -> None:
    from uav_predict.metrics import hdr_inside
    from uav_predict.self_scoring.kernels import hdr_draws, outside_hdr

    rng = np.random.default_rng(14)
    D = 2000
    for K in (1, 3, 13):
        mean = rng.normal(0, 2, (D, K, 2))
        root = rng.normal(0, 1, (D, K, 2, 2))
        cov = root @ np.swapaxes(root, -1, -2) + 0.1 * np.eye(2)
        cov[:, K // 2 + 1:] *= 10.0  # wide tails
        weight = rng.dirichlet(np.ones(K), D)
        truth = np.einsum('dk,dki->di', weight, mean) + rng.normal(0, 2.0, (D, 2))
        reference = hdr_inside(mean, cov, weight, truth, [0.9545], samples=2000)[:, 0]
        outside = np.concatenate([
            outside_hdr(truth[i:i + 100], mean[i:i + 100], cov[i:i + 100],
                        weight[i:i + 100], 0.9545, hdr_draws(i)) for i in range(0, D, 100)])
        agree = (reference == ~outside).mean()  # (both estimates: the reference's too)
        assert agree > (0.999 if K == 1 else 0.97), (K, agree)
        assert abs(reference.mean() - (1 - outside.mean())) < 0.006, K


@pytest.mark.parametrize('experts', [1, 3])
def test_the_cameras_own_score_is_the_mean_final_error_of_its_forecasts(experts: int) -> None:
    """With no discount to speak of, the final error self-scoring measured online on a camera
    is the FDE at 12 of every window with a whole future (stride 1: one per forecast), for
    the self-scored forecast, the model, the filter and each expert."""
    rng = np.random.default_rng(12)
    model = Shifted(0.4) if experts == 1 else Experts(0.4, -0.2, 0.1)
    kalman = KalmanCV(KalmanConfig(horizon=HORIZON))
    tracks = _tracks(4, 120, rng, drift_px=0.05)
    # a gap longer than max_coast_frames ends a track: its pending forecasts never mature
    tracks[2][70:70 + TrackerConfig().max_coast_frames + 1] = np.nan
    windows = cut_windows(tracks, stride=1)
    config = _filter_only(camera_half_life=1e12)
    if experts > 1:
        model.expert_names = ('slow', 'fast', 'even')
    scoring = SelfScoredModel(model, kalman, config).new_scoring()
    assert [s.forecasts for s in scoring.camera_scores()] == []
    gated = self_scored_windows(tracks, windows, model, kalman, config=config, scoring=scoring)
    [score] = scoring.camera_scores()
    assert score.camera == 'camera_optical_frame' and score.forecasts == len(windows)
    assert score.half_life == 1e12
    raw = model.predict(windows.observed_px)
    assert score.fde_px['self_scored'] == pytest.approx(_fde_at_12(gated, windows.future_px),
                                                       rel=1e-6)
    assert score.fde_px['filter'] == pytest.approx(
        _fde_at_12(kalman.predict(windows.observed_px), windows.future_px), rel=1e-6)
    if experts == 1:  # (with several, the model is their mixture at the shares of the time)
        assert score.fde_px['model'] == pytest.approx(_fde_at_12(raw, windows.future_px),
                                                      rel=1e-6)
    parts = model.parts if experts > 1 else [model]
    assert list(score.expert_fde_px.values()) == pytest.approx(
        [_fde_at_12(p.predict(windows.observed_px), windows.future_px) for p in parts],
        rel=1e-6)
    assert list(score.expert_fde_px) == (['slow', 'fast', 'even'] if experts > 1 else ['expert0'])
    assert score.ratio() == pytest.approx(score.fde_px['self_scored'] / score.fde_px['filter'])
    # the weights are those a new track on the camera gets
    fresh = scoring.expert_weights([10**6], ['camera_optical_frame'])[0]
    assert list(score.expert_shares.values()) == pytest.approx(fresh.tolist())
    assert score.model_weight == pytest.approx(fresh.sum())
    line = self_score_line('rnn_mdn', score.camera, score.summary())
    assert '\n' not in line and f'{len(windows)} forecasts' in line


def test_the_cameras_own_score_forgets_old_forecasts_at_its_half_life() -> None:
    """A model that is right, then wrong: the discounted score follows the recent forecasts."""
    rng = np.random.default_rng(13)
    kalman = KalmanCV(KalmanConfig(horizon=HORIZON))
    tracks = _tracks(2, 400, rng)
    scores = []
    for half_life in (1e12, 20.0):
        scoring = SelfScoring(HORIZON, _filter_only(camera_half_life=half_life))
        for offset, track in zip((0.0, 3.0), tracks, strict=True):
            windows = cut_windows([track], stride=1)
            self_scored_windows([track], windows, Shifted(offset), kalman, scoring=scoring)
        scores.append(scoring.camera_scores()[0].ratio('model'))
    assert scores[1] > 1.5 * scores[0]  # the recent, wrong forecasts weigh more
