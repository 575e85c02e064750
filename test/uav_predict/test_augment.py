"""Tests of the input augmentation: reproducibility, what is touched, and the recipe's rates."""

from __future__ import annotations

import numpy as np
import pytest
from paper_recipe import paper_augment as paper

from uav_common.errors import ConfigError
from uav_predict.data.augment import AugmentConfig, augment_windows, interpolate_keyframes

NOTHING = AugmentConfig(noise_sigma_px=(0.0, 0.0), interpolation_fraction=0.0, jump_fraction=0.0)


def curved_windows(count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``[W, 8, 2]`` observed and ``[W, 12, 2]`` future points on accelerating tracks."""
    t = np.arange(20, dtype=float)[None, :, None]
    start = rng.uniform(0, 1000, (count, 1, 2))
    velocity = rng.normal(0, 5, (count, 1, 2))
    acceleration = rng.normal(0, 0.5, (count, 1, 2)) + 0.3
    track = start + velocity * t + 0.5 * acceleration * t**2
    return track[:, :8], track[:, 8:]


def test_same_seed_same_result_and_inputs_untouched() -> None:
    observed, future = curved_windows(500, np.random.default_rng(0))
    before = observed.copy()
    a = augment_windows(observed, future, np.random.default_rng(5), AugmentConfig())
    b = augment_windows(observed, future, np.random.default_rng(5), AugmentConfig())
    c = augment_windows(observed, future, np.random.default_rng(6), AugmentConfig())
    np.testing.assert_array_equal(a[0], b[0])
    assert not np.allclose(a[0], c[0])
    np.testing.assert_array_equal(observed, before)


def test_targets_untouched_by_the_paper_recipe_and_disabled_is_identity() -> None:
    observed, future = curved_windows(200, np.random.default_rng(1))
    augmented, target = augment_windows(observed, future, np.random.default_rng(0),
                                        paper())
    np.testing.assert_array_equal(target, future)
    assert not np.allclose(augmented, observed)
    off = augment_windows(observed, future, np.random.default_rng(0),
                          paper(enabled=False))
    np.testing.assert_array_equal(off[0], observed)
    np.testing.assert_array_equal(off[1], future)


def test_paper_white_noise_has_the_configured_sigma_also_on_targets() -> None:
    observed, future = curved_windows(20000, np.random.default_rng(2))
    config = paper(noise_sigma_px=(1.5, 1.5), noise_on_targets=True,
                   interpolation_fraction=0.0, jump_fraction=0.0)
    augmented, target = augment_windows(observed, future, np.random.default_rng(0), config)
    assert np.std(augmented - observed) == pytest.approx(1.5, rel=0.02)
    assert np.std(target - future) == pytest.approx(1.5, rel=0.02)


def test_per_window_noise_sigma_is_log_uniform() -> None:
    observed, future = curved_windows(4000, np.random.default_rng(3))
    config = paper(interpolation_fraction=0.0, jump_fraction=0.0)
    augmented, _ = augment_windows(observed, future, np.random.default_rng(0), config)
    per_window = np.sqrt(np.mean((augmented - observed) ** 2, axis=(1, 2)))  # [W] px
    # The median of a log-uniform(0.2, 3) variable is the geometric mean of the bounds.
    assert np.median(per_window) == pytest.approx(np.sqrt(0.2 * 3.0), rel=0.1)
    assert np.quantile(per_window, 0.02) < 0.3
    assert np.quantile(per_window, 0.98) > 2.3


def test_interpolate_keyframes_matches_numpy_interp() -> None:
    rng = np.random.default_rng(4)
    observed = rng.normal(size=(3, 8, 2)) * 10
    keyframe = np.zeros((3, 8), dtype=bool)
    keyframe[:, [0, 7]] = True
    keyframe[1, 3] = True
    keyframe[2, [2, 5]] = True
    result = interpolate_keyframes(observed, keyframe)
    t = np.arange(8)
    for w in range(3):
        keys = np.flatnonzero(keyframe[w])
        for d in range(2):
            np.testing.assert_allclose(result[w, :, d], np.interp(t, keys, observed[w, keys, d]))


def test_interpolation_fraction_and_piecewise_linearity() -> None:
    observed, future = curved_windows(10000, np.random.default_rng(5))
    config = paper(noise_sigma_px=(0.0, 0.0), jump_fraction=0.0)
    augmented, _ = augment_windows(observed, future, np.random.default_rng(0), config)
    changed = ~np.isclose(augmented, observed).all(axis=(1, 2))
    # Some interpolated windows equal the originals only if all frames are key frames: never
    # with intervals >= 3, so the changed fraction estimates the configured 30%.
    assert changed.mean() == pytest.approx(0.3, abs=0.02)
    np.testing.assert_array_equal(augmented[:, [0, -1]], observed[:, [0, -1]])
    # Interpolated windows are piecewise linear with kinks only at interior key frames, of
    # which there are at most 2 among frames 1..6 when key frames are >= 3 apart.
    second = np.linalg.norm(np.diff(augmented[changed], n=2, axis=1), axis=-1)  # [W, 6]
    assert (second < 1e-6).sum(axis=1).min() >= 4


@pytest.mark.parametrize('spike', [True, False])
def test_jumps_are_spikes_or_steps_of_configured_size(spike: bool) -> None:
    observed, future = curved_windows(3000, np.random.default_rng(6))
    config = paper(noise_sigma_px=(0.0, 0.0), interpolation_fraction=0.0,
                   jump_fraction=1.0, spike_probability=1.0 if spike else 0.0)
    augmented, _ = augment_windows(observed, future, np.random.default_rng(0), config)
    offset = augmented - observed  # [W, T, 2]
    size = np.linalg.norm(offset, axis=-1)  # [W, T]
    moved = size > 1e-9
    assert not moved[:, 0].any()
    if spike:
        assert (moved.sum(axis=1) == 1).all()
    else:
        onset = moved.argmax(axis=1)
        assert (moved == (np.arange(8)[None] >= onset[:, None])).all()
        np.testing.assert_allclose(offset, offset[np.arange(3000), onset][:, None, :] * moved[
            ..., None], atol=1e-9)
    jump = size.max(axis=1)
    assert jump.min() >= 5.0 and jump.max() <= 80.0
    assert np.median(jump) == pytest.approx(42.5, rel=0.1)


def test_log_uniform_jumps_are_heavy_tailed_within_bounds() -> None:
    observed, future = curved_windows(6000, np.random.default_rng(9))
    config = paper(noise_sigma_px=(0.0, 0.0), interpolation_fraction=0.0,
                   jump_fraction=1.0, spike_probability=1.0, jump_px=(5.0, 250.0),
                   jump_distribution='log_uniform')
    augmented, _ = augment_windows(observed, future, np.random.default_rng(0), config)
    jump = np.linalg.norm(augmented - observed, axis=-1).max(axis=1)
    assert jump.min() >= 5.0 and jump.max() <= 250.0
    # log-uniform: the median is the geometric mean of the bounds, and log size is uniform.
    assert np.median(jump) == pytest.approx(np.sqrt(5.0 * 250.0), rel=0.08)
    shares = np.histogram(np.log(jump), bins=4, range=(np.log(5.0), np.log(250.0)))[0] / 6000
    np.testing.assert_allclose(shares, 0.25, atol=0.03)


def test_jump_fraction_rate() -> None:
    observed, future = curved_windows(10000, np.random.default_rng(7))
    config = paper(noise_sigma_px=(0.0, 0.0), interpolation_fraction=0.0)
    augmented, _ = augment_windows(observed, future, np.random.default_rng(0), config)
    jumped = np.linalg.norm(augmented - observed, axis=-1).max(axis=1) > 1.0
    assert jumped.mean() == pytest.approx(0.2, abs=0.02)


def test_nothing_enabled_is_identity() -> None:
    observed, future = curved_windows(100, np.random.default_rng(8))
    augmented, target = augment_windows(observed, future, np.random.default_rng(0), NOTHING)
    np.testing.assert_array_equal(augmented, observed)
    np.testing.assert_array_equal(target, future)


@pytest.mark.parametrize(('field', 'value'), [('noise_sigma_px', (0.0, 1.0)),
                                               ('noise_sigma_px', (3.0, 0.2)),
                                               ('interpolation_fraction', 1.5),
                                               ('keyframe_interval', (1, 4)),
                                               ('jump_px', (10.0, 5.0)),
                                               ('spike_probability', -0.1),
                                               ('jump_distribution', 'pareto')])
def test_config_validation_names_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field):
        AugmentConfig(**{field: value})


def test_log_uniform_jumps_need_a_positive_low_bound() -> None:
    with pytest.raises(ConfigError, match='jump_px'):
        AugmentConfig(jump_px=(0.0, 80.0), jump_distribution='log_uniform')


def test_artefacts_on_targets_put_steps_in_the_future_part_too() -> None:
    observed, future = curved_windows(4000, np.random.default_rng(1))
    config = paper(noise_sigma_px=(0.0, 0.0), interpolation_fraction=0.0,
                   jump_fraction=1.0, jump_px=(10.0, 10.0), spike_probability=0.0,
                   artefacts_on_targets=True)
    new_observed, new_future = augment_windows(observed, future, np.random.default_rng(3),
                                               config)
    observed_hit = np.abs(new_observed - observed).max(axis=(1, 2)) > 1e-9
    future_hit = np.abs(new_future - future).max(axis=(1, 2)) > 1e-9
    # A persistent step always reaches the last future frame: every window's targets move.
    assert future_hit.all()
    # The onset is uniform over frames 1..T+N-1: steps that start in the future part leave
    # the observed part clean (about N / (T + N - 1) of the windows).
    T, N = observed.shape[1], future.shape[1]
    assert (~observed_hit).mean() == pytest.approx(N / (T + N - 1), abs=0.03)
    shift = np.linalg.norm(new_future[:, -1] - future[:, -1], axis=1)
    np.testing.assert_allclose(shift, 10.0)


def test_acceleration_noise_is_a_white_acceleration_on_the_whole_window() -> None:
    observed, future = curved_windows(3000, np.random.default_rng(2))
    config = paper(noise_sigma_px=(0.0, 0.0), interpolation_fraction=0.0,
                   jump_fraction=0.0, acceleration_noise_px=(0.4, 0.4))
    new_observed, new_future = augment_windows(observed, future, np.random.default_rng(4),
                                               config)
    added = np.concatenate([new_observed - observed, new_future - future], axis=1)
    # Twice-integrated white noise: its second difference is white with the configured sigma,
    # and the targets move too.
    second = np.diff(added, 2, axis=1)
    assert second.std() == pytest.approx(0.4, rel=0.03)
    lag1 = (second[:, 1:] * second[:, :-1]).mean() / second.var()
    assert abs(lag1) < 0.03
    assert np.abs(new_future - future).max() > 1.0


def test_velocity_noise_is_a_mean_reverting_velocity_on_the_whole_window() -> None:
    observed, future = curved_windows(4000, np.random.default_rng(3))
    config = paper(noise_sigma_px=(0.0, 0.0), interpolation_fraction=0.0,
                   jump_fraction=0.0, velocity_noise_px=(0.5, 0.5),
                   velocity_noise_tau_frames=(5.0, 5.0))
    new_observed, new_future = augment_windows(observed, future, np.random.default_rng(4),
                                               config)
    added = np.concatenate([new_observed - observed, new_future - future], axis=1)
    # Its first difference is the velocity: stationary with the configured sigma, correlated
    # over lags as exp(-lag / tau), so a change seen in the observed frames does not last.
    velocity = np.diff(added, axis=1)  # [W, 19, 2]
    assert velocity.std() == pytest.approx(0.5, rel=0.03)
    for lag in (1, 5, 10):
        corr = (velocity[:, lag:] * velocity[:, :-lag]).mean() / velocity.var()
        assert corr == pytest.approx(np.exp(-lag / 5.0), abs=0.03)
    assert np.abs(new_future - future).max() > 1.0
    # Off by default.
    assert AugmentConfig().velocity_noise_px == (0.0, 0.0)


@pytest.mark.parametrize(('field', 'value'), [('velocity_noise_px', (0.0, 1.0)),
                                               ('velocity_noise_px', (2.0, 1.0)),
                                               ('velocity_noise_tau_frames', (0.0, 5.0)),
                                               ('velocity_noise_tau_frames', (5.0, 2.0))])
def test_velocity_noise_validation_names_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field):
        AugmentConfig(**{field: value})


def test_future_only_acceleration_noise_leaves_the_observed_track_alone() -> None:
    observed, future = curved_windows(3000, np.random.default_rng(6))
    config = paper(noise_sigma_px=(0.0, 0.0), interpolation_fraction=0.0,
                   jump_fraction=0.0, acceleration_noise_px=(0.4, 0.4),
                   acceleration_noise_future_only=True)
    new_observed, new_future = augment_windows(observed, future, np.random.default_rng(4),
                                               config)
    np.testing.assert_array_equal(new_observed, observed)
    added = new_future - future  # [W, N, 2]: a drift from rest at the last observed frame
    steps = np.arange(1, future.shape[1] + 1)
    # Twice-integrated white noise from rest: variance 0.16 * sum_{k<=n} k^2 at step n.
    expected = 0.4 ** 2 * np.cumsum(steps ** 2)
    np.testing.assert_allclose(added.var(axis=(0, 2)), expected, rtol=0.08)
    assert np.abs(added.mean(axis=(0, 2))).max() < 0.1 * np.sqrt(expected[-1])


def test_correlated_label_noise_is_ar1_across_observed_and_future_points() -> None:
    observed, future = curved_windows(6000, np.random.default_rng(9))
    white = paper(noise_sigma_px=(1.5, 1.5), noise_on_targets=True,
                  interpolation_fraction=0.0, jump_fraction=0.0)
    correlated = paper(noise_sigma_px=(1.5, 1.5), noise_on_targets=True,
                       noise_correlation_frames=(3.0, 3.0),
                       interpolation_fraction=0.0, jump_fraction=0.0)
    new_observed, new_future = augment_windows(observed, future, np.random.default_rng(4),
                                               correlated)
    noise = np.concatenate([new_observed - observed, new_future - future], axis=1)
    # the same sigma, and a lag-k correlation of exp(-k / tau), also across the boundary
    # between the last observed and the first future point
    assert noise.std() == pytest.approx(1.5, rel=0.03)
    for lag in (1, 2, 5):
        corr = (noise[:, lag:] * noise[:, :-lag]).mean() / noise.var()
        assert corr == pytest.approx(np.exp(-lag / 3.0), abs=0.03)
    boundary = (noise[:, 8] * noise[:, 7]).mean() / noise.var()
    assert boundary == pytest.approx(np.exp(-1 / 3.0), abs=0.04)
    # correlated in the shipped recipe (the defaults), white in the paper's
    assert AugmentConfig().noise_correlation_frames == (0.5, 4.0)
    assert paper().noise_correlation_frames == (0.0, 0.0)
    plain = augment_windows(observed, future, np.random.default_rng(4), white)[0] - observed
    assert abs((plain[:, 1:] * plain[:, :-1]).mean()) / plain.var() < 0.03
    # its draws come after all others: switching it on moves no jump
    jumps = dict(noise_sigma_px=(0.0, 0.0), interpolation_fraction=0.5, jump_fraction=0.5)
    np.testing.assert_array_equal(
        augment_windows(observed, future, np.random.default_rng(2), paper(**jumps))[0],
        augment_windows(observed, future, np.random.default_rng(2),
                        paper(**jumps, noise_correlation_frames=(1.0, 4.0)))[0])


@pytest.mark.parametrize('value', [(0.0, 2.0), (3.0, 1.0), (-1.0, -1.0)])
def test_noise_correlation_validation_names_field(value: tuple[float, float]) -> None:
    with pytest.raises(ConfigError, match='noise_correlation_frames'):
        AugmentConfig(noise_correlation_frames=value)
