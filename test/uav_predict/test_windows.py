"""The evaluation protocol: window placement, the clean subset, and the real window counts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uav_common.errors import ConfigError
from uav_predict.data.annotations import AnnotatedSequence, read_annotations
from uav_predict.data.windows import clean_mask, cut_windows, window_starts


def test_window_starts_follow_runs_of_present_frames() -> None:
    present = np.ones(60, dtype=bool)
    present[25] = False  # runs: [0, 25) and [26, 60)
    # run 1 (25 frames): starts 0, 5; run 2 (34 frames): 26, 31, 36 (36 + 20 = 56 <= 60)
    np.testing.assert_array_equal(window_starts(present, 20, 5), [0, 5, 26, 31, 36])
    assert window_starts(np.ones(19, bool), 20, 5).size == 0
    np.testing.assert_array_equal(window_starts(np.ones(20, bool), 20, 5), [0])
    assert window_starts(np.zeros(50, bool), 20, 5).size == 0


def test_windows_are_contiguous_present_and_match_the_track() -> None:
    rng = np.random.default_rng(3)
    track = np.cumsum(rng.normal(size=(400, 2)), axis=0)
    track[rng.random(400) < 0.03] = np.nan
    windows = cut_windows([track], stride=3)
    assert len(windows) > 0
    for i in range(len(windows)):
        s = windows.start_frame[i]
        np.testing.assert_array_equal(windows.observed_px[i], track[s:s + 8])
        np.testing.assert_array_equal(windows.future_px[i], track[s + 8:s + 20])
    assert np.all(np.isfinite(windows.observed_px)) and np.all(np.isfinite(windows.future_px))
    # every window the protocol allows is there: a brute-force recount
    present = np.all(np.isfinite(track), axis=1)
    expected, run_start = [], None
    for f in range(len(track) + 1):
        if f < len(track) and present[f]:
            run_start = f if run_start is None else run_start
            continue
        if run_start is not None:
            expected += list(range(run_start, f - 19, 3))
        run_start = None
    np.testing.assert_array_equal(windows.start_frame, expected)
    assert set(windows.sequence) == {'track_0'}


def test_clean_threshold_is_inclusive_and_covers_all_twenty_frames() -> None:
    base = np.stack([np.arange(20.0) * 3, np.zeros(20)], axis=1)  # constant velocity
    at_limit, over = base.copy(), base.copy()
    at_limit[19, 1] += 15.0  # last future frame: second difference of exactly 15 px
    over[19, 1] += 15.001
    early = base.copy()
    early[1, 0] += 8.0  # observed part: second differences 16 and 8 px
    obs = np.stack([base, at_limit, over, early])
    np.testing.assert_array_equal(clean_mask(obs[:, :8], obs[:, 8:], 15.0),
                                  [True, True, False, False])
    np.testing.assert_array_equal(clean_mask(obs[:, :8], obs[:, 8:], 20.0),
                                  [True, True, True, True])


def test_sequences_keep_names_and_image_sizes() -> None:
    track = np.stack([np.arange(30.0), np.arange(30.0)], axis=1)
    seq = AnnotatedSequence('s', track, (1920, 1080), Path('s.txt'))
    windows = cut_windows([seq, track[:10]])
    assert len(windows) == 3
    assert list(windows.sequence) == ['s'] * 3
    np.testing.assert_array_equal(windows.image_size_px, [[1920, 1080]] * 3)
    assert len(cut_windows([track[:19]])) == 0
    # Annotated images are centred in the middle; a bare array has no image frame.
    frames = windows.frames()
    np.testing.assert_array_equal(frames.centre_px, [[960.0, 540.0]] * 3)
    np.testing.assert_array_equal(frames.width_px, [1920.0] * 3)
    assert cut_windows([seq, track]).frames() is None
    assert windows.select(np.array([0, 2])).frames().centre_px.shape == (2, 2)


@pytest.mark.parametrize('kwargs', [{'stride': 0}, {'observed': 0}, {'future': -1},
                                    {'clean_threshold_px': float('nan')},
                                    {'clean_threshold_px': 0.0}])
def test_invalid_parameters_are_named(kwargs: dict) -> None:
    name = next(iter(kwargs))
    with pytest.raises(ConfigError, match=name):
        cut_windows([np.zeros((30, 2))], **kwargs)


@pytest.mark.data
def test_real_window_counts(shared_data: Path) -> None:
    windows = cut_windows(read_annotations(shared_data / 'anti_uav410' / 'val'))
    assert (len(windows), int(windows.clean.sum())) == (18095, 13848)
