"""Missed detections in training (``augment.miss_fraction``): the draw, its place in the random
stream, the filled and marked windows, and a training run with them."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uav_common.configuration import to_mapping
from uav_common.errors import ConfigError
from uav_predict.data.augment import AugmentConfig, augment_misses, augment_windows
from uav_predict.data.misses import window_misses
from uav_predict.data.windows import cut_training_windows
from uav_predict.model import ModelConfig
from uav_predict.predictors.gaps import fill_holes
from uav_predict.predictors.rnn_mdn import load_predictor
from uav_predict.training.config import RunConfig, TrainConfig, load_run_config
from uav_predict.training.loop import augmented_inputs, encode_windows, train

MISSES = dataclasses.replace(AugmentConfig(), miss_fraction=0.5)
NO_MISSES = dataclasses.replace(AugmentConfig(), miss_fraction=0.0)


def _runs(mask: np.ndarray) -> list[int]:
    """Lengths of the runs of True in the 1D ``mask``."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return (edges[1::2] - edges[0::2]).tolist()


@pytest.mark.parametrize(('rate', 'burst'), [(0.1, 1.0), (0.3, 1.0), (0.2, 3.0), (0.4, 8.0)])
def test_the_rate_and_the_mean_burst_are_as_drawn(rate: float, burst: float) -> None:
    long = window_misses(np.random.default_rng(1), 40, 5000, 1.0, (rate, rate), (burst, burst))
    hidden = ~long[:, :-1]
    assert abs(hidden.mean() - rate) < 0.015, hidden.mean()
    runs = [r for row in hidden for r in _runs(row)]
    assert abs(np.mean(runs) - burst) < 0.08 * burst, np.mean(runs)
    short = window_misses(np.random.default_rng(2), 50_000, 8, 1.0, (rate, rate),
                          (burst, burst))
    # a little below the rate: windows left with one detection get one back
    assert rate - 0.03 < (~short[:, :-1]).mean() <= rate + 0.01


def test_only_the_chosen_share_of_windows_has_misses() -> None:
    present = window_misses(np.random.default_rng(3), 40_000, 8, 0.25, (0.4, 0.4), (1.0, 1.0))
    hit = (~present).any(axis=1).mean()
    assert 0.9 * 0.25 * (1 - 0.6 ** 7) < hit < 0.25 + 0.01


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 300), st.integers(2, 20), st.floats(0.0, 1.0),
       st.tuples(st.floats(0.0, 0.5), st.floats(0.0, 0.5)).map(sorted),
       st.tuples(st.floats(1.0, 12.0), st.floats(1.0, 12.0)).map(sorted),
       st.integers(0, 2**63 - 1))
def test_the_last_frame_is_never_hidden_and_two_detections_stay(count, frames, fraction, rate,
                                                                  burst, seed):
    present = window_misses(np.random.default_rng(seed), count, frames, fraction,
                            tuple(rate), tuple(burst))
    assert present.shape == (count, frames)
    assert present[:, -1].all()
    assert (present.sum(axis=1) >= 2).all()
    again = window_misses(np.random.default_rng(seed), count, frames, fraction,
                          tuple(rate), tuple(burst))
    np.testing.assert_array_equal(present, again)


def _windows(count: int = 400) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(4)
    velocity = rng.uniform(-5, 5, (count, 1, 2))
    whole = rng.uniform(100, 900, (count, 1, 2)) + velocity * np.arange(20)[None, :, None]
    return whole[:, :8], whole[:, 8:]


def test_the_draw_depends_on_the_seed() -> None:
    a, b = (augment_misses(np.random.default_rng(s), 500, 8, MISSES) for s in (5, 6))
    assert a is not None and b is not None and (a != b).any()


def test_off_draws_nothing_and_on_changes_no_other_draw() -> None:
    """With the option off the stream is that of a config without it; with it on the
    augmented windows are the same, the misses drawn after them."""
    observed, future = _windows()
    streams = [np.random.default_rng(7) for _ in range(3)]
    plain = augment_windows(observed, future, streams[0], NO_MISSES)
    off = augment_windows(observed, future, streams[1], NO_MISSES)
    assert augment_misses(streams[1], len(observed), 8, NO_MISSES) is None
    assert streams[0].bit_generator.state == streams[1].bit_generator.state
    on = augment_windows(observed, future, streams[2], MISSES)
    for a, b, c in zip(plain, off, on, strict=True):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)
    assert augment_misses(streams[2], len(observed), 8, MISSES) is not None
    disabled = dataclasses.replace(MISSES, enabled=False)
    assert augment_misses(np.random.default_rng(0), 10, 8, disabled) is None


def test_hidden_frames_are_filled_and_marked() -> None:
    observed, future = _windows(50)
    observed = observed + np.random.default_rng(8).normal(0, 2.0, observed.shape)
    present = window_misses(np.random.default_rng(9), 50, 8, 1.0, (0.4, 0.4), (2.0, 2.0))
    assert (~present).any()
    marked = encode_windows(observed, future, 0.5, present=present, presence_input=True)
    filled = encode_windows(fill_holes(observed, present), future, 0.5)
    np.testing.assert_array_equal(marked.features[..., :4], filled.features)
    np.testing.assert_array_equal(marked.features[..., 4], present.astype(np.float32))
    np.testing.assert_array_equal(marked.targets, filled.targets)
    complete = encode_windows(observed, future, 0.5, presence_input=True)
    assert (complete.features[..., 4] == 1).all()


def test_training_windows_carry_the_mask_only_for_a_presence_model() -> None:
    observed, future = _windows(60)
    windows = cut_training_windows(list(np.concatenate([observed, future], axis=1)), 8, 12, 5)
    marked = augmented_inputs(windows, None, np.random.default_rng(1), MISSES,
                              ModelConfig(presence_input=True))
    blind = augmented_inputs(windows, None, np.random.default_rng(1), MISSES,
                             ModelConfig(presence_input=False))
    assert marked.features.shape[-1] == 5 and blind.features.shape[-1] == 4
    assert (marked.features[..., 4] == 0).any()
    np.testing.assert_array_equal(marked.features[..., :4], blind.features)


@pytest.mark.parametrize('changes', [
    {'miss_fraction': 1.5}, {'miss_fraction': -0.1}, {'miss_fraction': True},
    {'miss_rate': (0.3, 0.1)}, {'miss_rate': (-0.1, 0.2)}, {'miss_rate': (0.0, 0.6)},
    {'miss_rate': (0.0, 0.9), 'miss_burst_frames': (3.0, 5.0)}, {'miss_rate': (0.0,)},
    {'miss_burst_frames': (0.5, 3.0)}, {'miss_burst_frames': (4.0, 2.0)},
    {'miss_burst_frames': (1.0, float('inf'))}])
def test_bad_miss_settings_are_refused_by_name(changes: dict[str, object]) -> None:
    name = 'miss_rate' if 'miss_rate' in changes else next(iter(changes))
    with pytest.raises(ConfigError, match=name) as info:
        dataclasses.replace(AugmentConfig(), **changes)
    assert '\n' not in str(info.value)


def test_bursts_that_need_a_lower_rate_are_allowed_with_longer_bursts() -> None:
    assert dataclasses.replace(AugmentConfig(), miss_rate=(0.0, 0.7),
                               miss_burst_frames=(3.0, 10.0)).miss_rate == (0.0, 0.7)


def test_the_experiment_configs_are_the_recipe_with_and_without_misses(project_root: Path
                                                                        ) -> None:
    """train_presence_misses.yaml (the name the anti_uav members record) is the shipped
    recipe; train_tgt_k3_heavy_corr.yaml (the recipe without them) differs from it in the
    misses and the presence input only."""
    experiments = project_root / 'config' / 'experiments'
    default = to_mapping(RunConfig())

    def changed(name: str) -> set[str]:
        config = to_mapping(load_run_config(experiments / name))
        return {f'{section}.{key}' for section, values in config.items()
                for key, value in values.items() if default[section][key] != value}

    assert changed('train_presence_misses.yaml') == set()
    assert changed('train_tgt_k3_heavy_corr.yaml') == {'model.presence_input',
                                                       'augment.miss_fraction'}


def test_a_presence_model_trains_with_misses(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    t = np.arange(40)[:, None]
    tracks = [rng.uniform(200, 800, 2) + rng.uniform(-5, 5, 2) * t
              + rng.normal(0, 0.3, (40, 2)) for _ in range(30)]
    config = RunConfig(model=ModelConfig(components=1, embedding_size=16, hidden_size=16,
                                         head_size=16, presence_input=True),
                       augment=MISSES,
                       train=TrainConfig(epochs=1, batch_size=64, stride=4, num_threads=1))
    result = train(tracks, config, tmp_path / 'run', progress=False)
    assert np.isfinite(result.best_val_nll)
    predictor = load_predictor(tmp_path / 'run')
    assert predictor.presence_input
    window = tracks[0][None, :10].copy()
    window[0, [3, 6]] = np.nan
    assert predictor.predict(window).is_finite()
