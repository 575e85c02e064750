"""Windows with missed frames (NaN rows): every predictor reads them, with the real filter,
baselines and a real (small, untrained) LSTM-MDN."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from filterpy.kalman import KalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st

from uav_predict.errors import UavPredictError
from uav_predict.model import MdnLstm, ModelConfig
from uav_predict.predictors.gaps import (
    fill_holes,
    fill_interior,
    pattern_groups,
    present_rows,
    trailing_misses,
)
from uav_predict.predictors.kalman import KalmanConfig, KalmanCV, cv_model, initial_state
from uav_predict.predictors.last_point import LastPoint
from uav_predict.predictors.linear import LinearLastTwo, LinearLeastSquares
from uav_predict.predictors.rnn_mdn import RnnMdnPredictor

T, N = 8, 12


def _line(B: int, L: int, rng: np.random.Generator) -> np.ndarray:
    start = rng.uniform(100, 500, (B, 1, 2))
    velocity = rng.uniform(-4, 4, (B, 1, 2))
    return start + velocity * np.arange(L)[None, :, None]


def _filterpy_coasting(window: np.ndarray, config: KalmanConfig) -> tuple[np.ndarray, np.ndarray]:
    """filterpy's filter over one window: predict every frame, update on the detections."""
    F, Q, H, R = cv_model(config)
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.F, kf.Q, kf.H, kf.R = F, Q, H, R
    first = int(np.flatnonzero(np.isfinite(window[:, 0]))[0])
    x0, P0 = initial_state(window[first][None], config)
    kf.x, kf.P = x0[0].copy(), P0[0].copy()
    for t in range(first + 1, window.shape[0]):
        kf.predict()
        if np.isfinite(window[t, 0]):
            kf.update(window[t])
    means, covs = [], []
    for _ in range(config.horizon):
        kf.predict()
        means.append(H @ kf.x)
        covs.append(H @ kf.P @ H.T + R)
    return np.array(means), np.array(covs)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.booleans(), min_size=T, max_size=T + 6), st.integers(0, 2**32 - 1))
def test_the_filter_coasts_through_missed_frames_as_filterpy_does(pattern, seed):
    pattern[int(np.random.default_rng(seed).integers(len(pattern)))] = True  # one detection
    rng = np.random.default_rng(seed)
    window = _line(3, len(pattern), rng) + rng.normal(0, 1.5, (3, len(pattern), 2))
    window[:, ~np.array(pattern)] = np.nan
    made = KalmanCV().predict(window)
    for b in range(3):
        mean, cov = _filterpy_coasting(window[b], KalmanConfig())
        np.testing.assert_allclose(made.mean_px[b, :, 0], mean, rtol=1e-9, atol=1e-7)
        np.testing.assert_allclose(made.cov_px2[b, :, 0], cov, rtol=1e-9, atol=1e-7)


def test_patterns_are_cached_and_the_filter_runs_each_tracks_own_pattern():
    rng = np.random.default_rng(6)
    window = _line(40, T + 2, rng) + rng.normal(0, 1.5, (40, T + 2, 2))
    window[:20, [1, 4, T + 1]] = np.nan  # two patterns of 20 tracks each
    window[20:, [0, 5]] = np.nan
    kalman = KalmanCV()
    made = kalman.predict(window)
    cached = len(kalman._maps)
    again = kalman.predict(window)
    assert len(kalman._maps) == cached  # the second batch reuses the maps
    np.testing.assert_array_equal(made.mean_px, again.mean_px)
    present = np.isfinite(window[..., 0])
    direct = kalman.forecast(*kalman.filter(window, present))  # per-track patterns at once
    np.testing.assert_allclose(direct.mean_px, made.mean_px, rtol=1e-9, atol=1e-7)
    np.testing.assert_allclose(direct.cov_px2, made.cov_px2, rtol=1e-9, atol=1e-7)
    for b in (0, 39):
        mean, cov = _filterpy_coasting(window[b], KalmanConfig())
        np.testing.assert_allclose(made.mean_px[b, :, 0], mean, rtol=1e-9, atol=1e-7)
        np.testing.assert_allclose(made.cov_px2[b, :, 0], cov, rtol=1e-9, atol=1e-7)


def test_a_window_without_misses_is_forecast_exactly_as_before():
    rng = np.random.default_rng(1)
    window = _line(5, T, rng) + rng.normal(0, 1.0, (5, T, 2))
    padded = np.concatenate([np.full((5, 4, 2), np.nan), window], axis=1)  # nothing before
    for predictor in (KalmanCV(), LastPoint(), LinearLeastSquares(), LinearLastTwo()):
        a, b = predictor.predict(window), predictor.predict(padded)
        np.testing.assert_allclose(a.mean_px, b.mean_px, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(a.cov_px2, b.cov_px2, rtol=1e-12, atol=1e-9)


def test_baselines_use_the_detections_they_have_at_their_frame_times():
    rng = np.random.default_rng(2)
    window = _line(4, T + 3, rng)  # exact straight lines
    window[:, [2, 5, T + 1, T + 2]] = np.nan  # misses, the last two frames among them
    steps = np.arange(1, N + 1)[None, :, None]
    velocity = window[:, 1] - window[:, 0]
    truth = window[:, T, None] + (2 + steps) * velocity[:, None]  # from frame T, the last seen
    for predictor in (LinearLeastSquares(), LinearLastTwo()):
        np.testing.assert_allclose(predictor.predict(window).point_px(), truth, atol=1e-9)
    held = LastPoint().predict(window)
    np.testing.assert_allclose(held.point_px(), np.repeat(window[:, T][:, None], N, 1))
    # its spread grows from the last detection, not from the current frame
    assert held.cov_px2[0, 0, 0, 0, 0] > LastPoint().predict(window[:, :T + 1]).cov_px2[
        0, 0, 0, 0, 0]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_baselines_read_every_rows_own_misses_at_once(seed):
    """Each row of a batch, its own pattern of misses: the line through its detections
    (``np.polyfit`` at their frames), the last of them, a step spread from its own moves."""
    rng = np.random.default_rng(seed)
    B, L = 6, T + 4
    window = np.cumsum(rng.normal(0, 3, (B, L, 2)), axis=1) + 300.0
    window[rng.random((B, L)) < 0.35] = np.nan
    window[np.arange(B), rng.integers(0, L, B)] = 200.0  # at least one detection each
    line, held = LinearLeastSquares().predict(window), LastPoint().predict(window)
    for b in range(B):
        frames = np.flatnonzero(np.isfinite(window[b, :, 0]))
        points = window[b, frames]
        if frames.size >= 2:
            fit = np.polyfit(frames, points, 1)  # [2 (slope, intercept), 2 axes]
            ahead = L - 1 + np.arange(1, N + 1)[:, None]
            np.testing.assert_allclose(line.point_px()[b], fit[0] * ahead + fit[1], atol=1e-6)
        np.testing.assert_allclose(held.point_px()[b], np.repeat(points[-1:], N, axis=0))
        moves = (np.mean(np.diff(points, axis=0) ** 2 / np.diff(frames)[:, None], axis=0)
                 if frames.size >= 2 else np.zeros(2))
        spread = np.maximum(moves, 1.5 ** 2) * (L - 1 - frames[-1] + 1.0) ** 2
        np.testing.assert_allclose(np.diagonal(held.cov_px2[b, 0, 0]), spread, rtol=1e-12)
        alone = LinearLeastSquares().predict(window[b:b + 1])  # the others do not matter
        np.testing.assert_allclose(alone.mean_px[0], line.mean_px[b], rtol=1e-12)


def test_a_window_with_one_detection_holds_it():
    window = np.full((2, T, 2), np.nan)
    window[0, 0] = window[1, 3] = (120.0, 80.0)  # one detection each, then misses
    for predictor in (LinearLeastSquares(), LinearLastTwo(), LastPoint(), KalmanCV()):
        made = predictor.predict(window)
        np.testing.assert_allclose(made.point_px(), np.full((2, N, 2), (120.0, 80.0)))
        assert made.is_finite()


def test_holes_are_filled_exactly_on_straight_lines():
    rng = np.random.default_rng(3)
    window = _line(6, T, rng)
    holes = window.copy()
    holes[0, [0, 1]] = holes[1, [3, 4, 5]] = holes[2, [6, 7]] = holes[3, 1:7] = np.nan
    present = present_rows(holes, 'test')
    np.testing.assert_allclose(fill_holes(holes, present), window, atol=1e-9)
    one = window[4:5].copy()
    one[:, 1:] = np.nan  # a single detection: held
    np.testing.assert_allclose(fill_holes(one, present_rows(one, 'test')),
                               np.repeat(window[4:5, :1], T, axis=1))
    assert trailing_misses(present).tolist() == [0, 0, 2, 0, 0, 0]
    # between detections only: leading and trailing misses stay NaN
    inner = fill_interior(holes)
    outside = np.isnan(holes[..., 0]) & ~np.isnan(inner[..., 0])
    np.testing.assert_allclose(inner[outside], window[outside], atol=1e-9)
    assert np.isnan(inner[0, [0, 1]]).all() and np.isnan(inner[2, [6, 7]]).all()
    np.testing.assert_allclose(inner[1], window[1], atol=1e-9)  # (holes 3-5: inside)
    assert fill_interior(window) is window  # nothing to fill


def test_malformed_windows_are_named():
    window = np.zeros((2, T, 2))
    window[1, 3, 0] = np.nan  # half a point
    with pytest.raises(UavPredictError, match=r'non-finite values in track\(s\) \[1\]'):
        KalmanCV().predict(window)
    with pytest.raises(UavPredictError, match='no detection'):
        KalmanCV().predict(np.full((1, T, 2), np.nan))


@pytest.fixture(scope='module')
def model() -> RnnMdnPredictor:
    torch.manual_seed(0)
    config = ModelConfig(observed=T, horizon=N, embedding_size=8, hidden_size=8, head_size=8)
    return RnnMdnPredictor(MdnLstm(config), num_threads=1)


def test_a_coasting_track_is_forecast_from_its_last_detection(model):
    rng = np.random.default_rng(4)
    track = _line(3, T + 5, rng) + rng.normal(0, 0.5, (3, T + 5, 2))
    for coast in (1, 3, 5):
        window = track[:, :T + coast].copy()
        window[:, T:] = np.nan  # missed since frame T - 1
        made = model.predict(window)
        at_detection = model.predict(track[:, :T])
        # the steps the forecast of the last detection reaches are its own
        np.testing.assert_allclose(made.mean_px[:, :N - coast], at_detection.mean_px[:, coast:],
                                   rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(made.cov_px2[:, :N - coast], at_detection.cov_px2[:, coast:],
                                   rtol=1e-6, atol=1e-6)
        # the later ones are at least as uncertain as that forecast's last step
        spread = np.trace(made.moment_matched_cov_px2()[:, -1], axis1=-2, axis2=-1)
        assert (spread >= np.trace(at_detection.moment_matched_cov_px2()[:, -1],
                                   axis1=-2, axis2=-1) * 0.999).all()
        assert made.is_finite()


def test_a_detected_track_with_holes_reads_them_filled(model):
    rng = np.random.default_rng(5)
    track = _line(2, T, rng)
    holes = track.copy()
    holes[:, [2, 4]] = np.nan
    # straight lines fill back to themselves: the model sees the complete window
    np.testing.assert_allclose(model.predict(holes).mean_px, model.predict(track).mean_px,
                               rtol=1e-5, atol=1e-4)


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 30), st.sampled_from([1, 8, 62, 63, 100]), st.integers(0, 2**32 - 1))
def test_pattern_groups_name_each_rows_pattern_once(rows: int, frames: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    present = rng.random((rows, frames)) < rng.uniform(0.3, 1.0)
    present[rng.random(rows) < 0.5] = present[0]  # repeated patterns
    first, inverse = pattern_groups(present)
    np.testing.assert_array_equal(present[first][inverse], present)
    assert len(np.unique(present[first], axis=0)) == first.size
