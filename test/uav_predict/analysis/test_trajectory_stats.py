"""Tests of the per-frame motion statistics and the divergences between two samples."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uav_common.errors import ConfigError
from uav_predict.analysis.trajectory_stats import (
    QUANTITIES,
    StatisticsConfig,
    compare_statistics,
    compute_statistics,
    divergence,
    shared_bins,
    split_present_runs,
    turning_angles_rad,
)
from uav_predict.errors import UavPredictError


def test_split_present_runs_cuts_at_every_absent_frame() -> None:
    centers = np.arange(10.0).repeat(2).reshape(10, 2)
    centers[[0, 4, 5, 9]] = np.nan
    runs = split_present_runs(centers)
    assert [len(r) for r in runs] == [3, 3]
    np.testing.assert_array_equal(runs[0], centers[1:4])
    np.testing.assert_array_equal(runs[1], centers[6:9])
    assert split_present_runs(centers, min_length=4) == []


def test_split_present_runs_keeps_a_fully_present_series_whole() -> None:
    centers = np.ones((7, 2))
    runs = split_present_runs(centers)
    assert len(runs) == 1 and runs[0].shape == (7, 2)


def test_constant_velocity_line_has_constant_speed_and_no_acceleration_or_turn() -> None:
    velocity = np.array([3.0, 4.0])  # 5 px/frame
    track = np.array([10.0, 20.0]) + np.arange(12)[:, None] * velocity
    stats = compute_statistics([track])
    np.testing.assert_allclose(stats.speed, 5.0)
    assert stats.speed.size == 11
    np.testing.assert_allclose(stats.acceleration, 0.0, atol=1e-12)
    assert stats.acceleration.size == 10
    np.testing.assert_allclose(stats.turning, 0.0, atol=1e-12)
    np.testing.assert_array_equal(stats.track_length, [12])


def test_circle_turns_by_its_angular_step_every_frame() -> None:
    step = 2.0 * math.pi / 36
    angle = step * np.arange(30)
    track = 100.0 * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    stats = compute_statistics([track])
    np.testing.assert_allclose(stats.turning, step, rtol=1e-9)
    np.testing.assert_allclose(stats.speed, 2 * 100.0 * math.sin(step / 2), rtol=1e-9)


def test_turning_ignores_steps_shorter_than_min_step() -> None:
    track = np.array([[0.0, 0.0], [0.3, 0.0], [0.3, 0.3], [5.0, 0.3], [5.0, 5.0]])
    assert turning_angles_rad(track, min_step_px=1.0).size == 1  # only (4.7, 0) -> (0, 4.7)
    assert turning_angles_rad(track, min_step_px=0.0).size == 3


def test_track_lengths_are_counted_per_track() -> None:
    stats = compute_statistics([np.zeros((5, 2)), np.zeros((1, 2)), np.zeros((30, 2))])
    np.testing.assert_array_equal(stats.track_length, [5, 1, 30])
    assert stats.speed.size == 4 + 0 + 29


def test_nan_in_a_track_is_rejected_by_index() -> None:
    bad = np.zeros((5, 2))
    bad[2, 1] = np.nan
    with pytest.raises(UavPredictError, match='track 1'):
        compute_statistics([np.zeros((5, 2)), bad])


@pytest.mark.parametrize('quantity', QUANTITIES)
def test_identical_samples_have_zero_divergence(quantity: str) -> None:
    sample = np.random.default_rng(0).lognormal(0.5, 1.0, 2000)
    result = divergence(quantity, sample, sample.copy())
    assert result.js_divergence_bits == pytest.approx(0.0, abs=1e-12)
    assert result.wasserstein == pytest.approx(0.0, abs=1e-12)


def test_divergences_grow_with_a_shift() -> None:
    rng = np.random.default_rng(1)
    base = rng.lognormal(1.0, 0.5, 5000)
    js, w = [], []
    for shift in (0.0, 0.5, 2.0, 8.0):
        result = divergence('speed', base, base + shift)
        js.append(result.js_divergence_bits)
        w.append(result.wasserstein)
    assert np.all(np.diff(js) > 0), js
    np.testing.assert_allclose(w, [0.0, 0.5, 2.0, 8.0], atol=1e-9)
    assert 0.0 <= js[-1] <= 1.0


def test_disjoint_samples_have_js_near_one_bit() -> None:
    result = divergence('speed', np.full(100, 1.0), np.full(100, 100.0))
    assert result.js_divergence_bits == pytest.approx(1.0, abs=1e-9)


def test_zero_values_fall_into_the_first_log_bin() -> None:
    edges = shared_bins([np.array([0.0, 0.0, 1.0]), np.array([5.0])], bins=10, log=True,
                        floor=0.1)
    assert edges[0] == 0.0 and edges[1] == pytest.approx(0.1)
    assert edges[-1] >= 5.0 and np.all(np.diff(edges) > 0)
    result = divergence('speed', np.array([0.0, 0.0, 1.0]), np.array([1.0, 2.0]))
    assert result.zero_fraction_a == pytest.approx(2 / 3)
    assert result.zero_fraction_b == 0.0


def test_compare_statistics_reports_every_quantity() -> None:
    rng = np.random.default_rng(4)
    tracks_a = [np.cumsum(rng.normal(0, 2, (40, 2)), axis=0) for _ in range(5)]
    tracks_b = [np.cumsum(rng.normal(0, 4, (60, 2)), axis=0) for _ in range(5)]
    results = compare_statistics(compute_statistics(tracks_a), compute_statistics(tracks_b))
    assert [r.quantity for r in results] == list(QUANTITIES)
    speed = results[0]
    assert speed.median_b > speed.median_a
    assert speed.js_divergence_bits > 0.05


def test_empty_sample_cannot_be_compared() -> None:
    with pytest.raises(UavPredictError, match='empty'):
        divergence('speed', np.zeros(0), np.ones(3))


def test_invalid_statistics_config_names_the_field() -> None:
    with pytest.raises(ConfigError, match='bins'):
        StatisticsConfig(bins=1)
    with pytest.raises(ConfigError, match='log_floor_speed'):
        StatisticsConfig(log_floor_speed=0.0)
