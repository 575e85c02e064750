"""Label styles as a training augmentation: each style leaves the evidence it should, only
in the share of windows it is drawn for, and a slowed window's future slows with it."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from digests import digest
from hypothesis import given, settings
from hypothesis import strategies as st
from paper_recipe import paper_augment

from uav_common.configuration import from_mapping, read_yaml
from uav_common.errors import ConfigError
from uav_predict.data.augment import LABEL_STYLES, AugmentConfig, augment_windows


def _windows(count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    velocity = rng.normal(0.0, 4.0, (count, 1, 2)) + rng.normal(0.0, 0.3, (count, 20, 2))
    track = rng.uniform(100, 900, (count, 1, 2)) + np.cumsum(velocity, axis=1)
    return track[:, :8], track[:, 8:]


def _only(style: str, **changes: object) -> AugmentConfig:
    weights = tuple(float(name == style) for name in LABEL_STYLES)
    return paper_augment(label_style_fraction=1.0, label_style_weights=weights, **changes)


def test_exact_windows_carry_no_noise_and_targets_stay() -> None:
    observed, future = _windows(200)
    out, fut = augment_windows(observed, future, np.random.default_rng(1), _only('exact'))
    np.testing.assert_array_equal(out, observed)
    np.testing.assert_array_equal(fut, future)


def test_rounded_windows_sit_on_the_half_pixel_grid() -> None:
    observed, future = _windows(200)
    out, _ = augment_windows(observed, future, np.random.default_rng(1), _only('rounded'))
    np.testing.assert_array_equal(out * 2.0, np.round(out * 2.0))
    assert np.abs(out - observed).max() <= 0.25 + 1e-12


def test_corner_rounded_windows_are_whole_pixel_boxes_of_one_size_per_window() -> None:
    observed, future = _windows(200)
    config = _only('rounded', rounding='corners', rounded_box_px=(3, 4))
    out, _ = augment_windows(observed, future, np.random.default_rng(1), config)
    odd = np.all(out * 2.0 % 2.0 == 1.0, axis=(1, 2))  # 3 px boxes: half-pixel centres
    even = np.all(out % 1.0 == 0.0, axis=(1, 2))  # 4 px boxes: whole-pixel centres
    assert np.all(odd ^ even) and 0.3 < odd.mean() < 0.7
    assert np.abs(out - observed).max() <= 0.5
    # the box sizes are drawn after everything else: the other styles' windows stay the same
    mixed = augment_windows(observed, future, np.random.default_rng(1),
                            paper_augment(label_style_fraction=1.0, rounding='corners'))[0]
    half = augment_windows(observed, future, np.random.default_rng(1),
                           paper_augment(label_style_fraction=1.0))[0]
    rounded_half = np.all(half * 2.0 == np.round(half * 2.0), axis=(1, 2))
    same = np.all(mixed == half, axis=(1, 2))
    assert np.all(same | rounded_half) and same.mean() > 0.7


def test_held_runs_are_capped_by_hold_max_run_frames() -> None:
    observed, future = _windows(400)
    config = _only('held', hold_probability=(0.9, 0.9), hold_max_run_frames=2,
                   artefacts_on_targets=True)
    out, fut = augment_windows(observed, future, np.random.default_rng(3), config)
    zero = np.all(np.diff(np.concatenate([out, fut], axis=1), axis=1) == 0, axis=-1)
    assert zero.mean() > 0.4 and not np.any(zero[:, 1:] & zero[:, :-1])


@settings(max_examples=25, deadline=None)
@given(st.floats(0.0, 0.9), st.integers(0, 2**32 - 1))
def test_held_labels_repeat_earlier_labels_at_the_drawn_rate(p: float, seed: int) -> None:
    observed, future = _windows(400, seed % 1000)
    config = _only('held', hold_probability=(p, p))
    out, _ = augment_windows(observed, future, np.random.default_rng(seed), config)
    zero = (np.abs(np.diff(out, axis=1)).max(axis=-1) == 0)
    assert abs(zero.mean() - p) < 0.05
    # every label is the truth of its own frame or of an earlier one
    for w in range(0, 400, 37):
        for t in range(8):
            assert any(np.array_equal(out[w, t], observed[w, s]) for s in range(t + 1))


def test_fps_converted_windows_duplicate_every_kth_frame() -> None:
    observed, future = _windows(300)
    config = _only('fps_converted', duplicate_every_frames=(3, 3))
    out, _ = augment_windows(observed, future, np.random.default_rng(2), config)
    zero = np.abs(np.diff(out, axis=1)).max(axis=-1) == 0  # [W, 7]
    counts = zero.sum(axis=1)
    assert set(counts.tolist()) <= {2, 3}  # 7 steps, one duplicate in 3 frames


def test_slow_windows_and_their_future_are_scaled_together() -> None:
    observed, future = _windows(300)
    config = _only('slow', slow_median_step_px=(0.2, 0.2))
    out, fut = augment_windows(observed, future, np.random.default_rng(3), config)
    median = np.median(np.linalg.norm(np.diff(out, axis=1), axis=-1), axis=1)
    np.testing.assert_allclose(median, 0.2, rtol=1e-9)
    whole_in = np.concatenate([observed, future], axis=1)
    whole_out = np.concatenate([out, fut], axis=1)
    factor = median / np.median(np.linalg.norm(np.diff(observed, axis=1), axis=-1), axis=1)
    expected = whole_in[:, :1] + (whole_in - whole_in[:, :1]) * factor[:, None, None]
    np.testing.assert_allclose(whole_out, expected, atol=1e-9)


def test_styles_reach_the_targets_with_artefacts_on_targets() -> None:
    observed, future = _windows(300)
    config = _only('held', hold_probability=(0.5, 0.5), artefacts_on_targets=True)
    _, fut = augment_windows(observed, future, np.random.default_rng(4), config)
    assert (np.abs(np.diff(fut, axis=1)).max(axis=-1) == 0).mean() > 0.4


def test_fraction_picks_that_share_and_the_rest_get_the_recipe() -> None:
    observed, future = _windows(4000)
    config = dataclasses.replace(AugmentConfig(), label_style_fraction=0.25,
                                 label_style_weights=(1.0, 0.0, 0.0, 0.0, 0.0))
    out, _ = augment_windows(observed, future, np.random.default_rng(5), config)
    untouched = np.all(out == observed, axis=(1, 2))
    assert abs(untouched.mean() - 0.25) < 0.03
    plain, _ = augment_windows(observed, future, np.random.default_rng(5), AugmentConfig())
    # the other windows are augmented exactly as without styles (styles are drawn last)
    np.testing.assert_array_equal(out[~untouched], plain[~untouched])


@pytest.mark.parametrize('changes', [
    {'label_style_fraction': 1.5}, {'label_style_weights': (1.0, 1.0)},
    {'label_style_weights': (0.0,) * 5}, {'hold_probability': (0.5, 1.0)},
    {'duplicate_every_frames': (1, 3)}, {'slow_median_step_px': (0.0, 1.0)},
    {'rounding': 'floor'}, {'rounded_box_px': (0, 4)}, {'hold_max_run_frames': 0}])
def test_bad_style_settings_are_refused_by_name(changes: dict[str, object]) -> None:
    with pytest.raises(ConfigError, match=next(iter(changes))):
        dataclasses.replace(AugmentConfig(), **changes)


#: Digests of the augmentation of ``_pinned_windows()`` with ``default_rng(7)``, per config of
#: ``_pinned_configs()``: the training augmentation of a seed and config never changes, so a
#: trained model's numbers stay reproducible.
_PINNED = {
    'shipped': 'd641e7f3246593e4',
    'label_styles_expert': '1e3f4cd93d11b4f3',
    'paper_all_styles': '1e9fd99e6ba1116a',
    'only_exact': '53c10d0591c2ed0f',
    'only_rounded': 'c66c4723bac932b9',
    'only_held': '886696ae2cf48f94',
    'only_fps_converted': '208c072fbac9f217',
    'only_slow': 'aa22be3f70420ac4',
}


def _pinned_configs() -> dict[str, AugmentConfig]:
    return {'shipped': AugmentConfig(),
            'label_styles_expert': dataclasses.replace(AugmentConfig(),
                                                       label_style_fraction=0.4),
            'paper_all_styles': paper_augment(label_style_fraction=1.0),
            **{f'only_{style}': _only(style) for style in LABEL_STYLES}}


def _pinned_windows() -> tuple[np.ndarray, np.ndarray]:
    observed, future = _windows(300)
    whole = np.concatenate([observed, future], axis=1)
    whole[:3] = whole[:3, :1]  # targets standing still: a median step of zero
    return whole[:, :8], whole[:, 8:]


@pytest.mark.parametrize('name', sorted(_PINNED))
def test_the_augmentation_of_a_seed_and_config_is_pinned(name: str) -> None:
    observed, future = _pinned_windows()
    out = augment_windows(observed, future, np.random.default_rng(7), _pinned_configs()[name])
    assert digest(*out) == _PINNED[name]


def test_the_shipped_label_styles_expert_keeps_the_meanings_it_was_trained_with(
        project_root: Path) -> None:
    """Its saved config predates ``rounding`` and ``hold_max_run_frames``: the defaults are
    the meanings it was trained with, and so is the config that trains it again."""
    saved = project_root / 'uav_predict' / 'models' / 'default' / 'label_styles_seed0'
    for path in (saved / 'config.yaml',
                 project_root / 'config' / 'defaults' / 'train_label_styles.yaml'):
        augment = from_mapping(AugmentConfig, read_yaml(path)['augment'], where='augment')
        assert augment.label_style_fraction == 0.4
        assert (augment.rounding, augment.hold_max_run_frames) == ('centre_half_px', None)
