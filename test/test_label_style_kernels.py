"""uav_common.label_styles: the kernels keep what each style promises, for a batch of tracks."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uav_common.errors import ConfigError
from uav_common.label_styles import (
    held_frames,
    hold_labels,
    round_labels,
    scale_motion,
    slow_factor,
)


def _held_frames_by_run(hold: np.ndarray, max_run: int | None) -> np.ndarray:
    """The run-by-run reading of :func:`held_frames` for one track ``hold [T]``."""
    source = np.zeros(len(hold), dtype=np.int64)
    run = 1
    for t in range(1, len(hold)):
        if hold[t] and (max_run is None or run < max_run):
            source[t], run = source[t - 1], run + 1
        else:
            source[t], run = t, 1
    return source


@settings(max_examples=60, deadline=None)
@given(st.lists(st.booleans(), min_size=1, max_size=60), st.sampled_from([None, 1, 2, 3, 6]))
def test_held_frames_follow_the_runs_and_their_cap(hold: list[bool], max_run: int | None) -> None:
    mask = np.array(hold)
    batch = held_frames(np.stack([mask, ~mask]), max_run=max_run)
    np.testing.assert_array_equal(batch[0], _held_frames_by_run(mask, max_run))
    np.testing.assert_array_equal(batch[1], _held_frames_by_run(~mask, max_run))
    runs = np.diff(np.flatnonzero(np.diff(batch[0], prepend=-1, append=-1) != 0))
    assert max_run is None or runs.max() <= max_run


def test_hold_labels_repeat_earlier_labels_bit_for_bit() -> None:
    labels = np.random.default_rng(0).normal(0.0, 100.0, (2, 5, 2))
    hold = np.array([[True, True, False, True, True], [False, False, True, False, False]])
    out = hold_labels(labels, hold, max_run=2)
    np.testing.assert_array_equal(out[0], labels[0, [0, 0, 2, 2, 4]])
    np.testing.assert_array_equal(out[1], labels[1, [0, 1, 1, 3, 4]])


def test_corner_rounding_writes_whole_pixel_boxes_and_centres_near_the_truth() -> None:
    rng = np.random.default_rng(1)
    center = rng.uniform(0.0, 640.0, (500, 2))
    box = rng.uniform(0.2, 30.0, (500, 2))
    rounded, size = round_labels(center, box, rounding='corners')
    assert size is not None
    np.testing.assert_array_equal(size, np.maximum(np.round(box), 1.0))
    np.testing.assert_array_equal(rounded - size / 2.0, np.floor(rounded - size / 2.0))
    assert np.abs(rounded - center).max() <= 0.5


def test_half_pixel_rounding_keeps_the_sizes() -> None:
    center = np.random.default_rng(2).uniform(0.0, 640.0, (500, 2))
    rounded, size = round_labels(center, None, rounding='centre_half_px')
    assert size is None
    np.testing.assert_array_equal(rounded * 2.0, np.round(rounded * 2.0))
    assert np.abs(rounded - center).max() <= 0.25


@pytest.mark.parametrize(('rounding', 'box', 'match'), [
    ('floor', np.ones((1, 2)), 'unknown rounding'), ('corners', None, 'needs box sizes')])
def test_a_bad_rounding_is_a_config_error(rounding: str, box: np.ndarray | None,
                                          match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        round_labels(np.zeros((1, 2)), box, rounding=rounding)


def test_slowing_gives_the_median_step_and_never_speeds_up() -> None:
    steps = np.array([[[3.0, 4.0]] * 9, [[0.03, 0.04]] * 9, [[0.0, 0.0]] * 9])  # 5, 0.05, 0
    track = np.cumsum(np.concatenate([np.full((3, 1, 2), 7.0), steps], axis=1), axis=1)
    factor = slow_factor(track, np.full(3, 0.5))
    np.testing.assert_allclose(factor, [0.1, 1.0, 1.0])
    slowed = scale_motion(track, factor)
    np.testing.assert_array_equal(slowed[:, 0], track[:, 0])
    np.testing.assert_allclose(np.linalg.norm(np.diff(slowed[0], axis=0), axis=1), 0.5)
    np.testing.assert_array_equal(slow_factor(track[:, :1], np.ones(3)), np.ones(3))
