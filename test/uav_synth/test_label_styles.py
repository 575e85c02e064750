"""Properties of the label styles: what each style promises about the labels it writes."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from digests import digest

from uav_common.errors import ConfigError
from uav_common.label_styles import STYLES
from uav_synth.label_style_config import (
    DetectedStyle,
    FpsConversionStyle,
    HeldStyle,
    KeyframeStyle,
    LabelStyleConfig,
    MixtureWeights,
    RoundedStyle,
    SlowStyle,
    with_weights,
)
from uav_synth.label_styles import (
    LabelTrack,
    draw_style,
    duplicated_frames,
    expected_zero_step_fraction,
    keyframe_mask,
    label_track,
    measure_style_evidence,
)


def _moving_track(rng: np.random.Generator, frames: int = 400) -> np.ndarray:
    """``[F, 2]`` px: a smooth curve through the image that moves 3-8 px every frame."""
    t = np.arange(frames) / 30.0
    speed = rng.uniform(90, 240)  # px/s
    heading = rng.uniform(0, 2 * np.pi) + 0.3 * np.sin(1.3 * t)
    steps = np.stack([np.cos(heading), np.sin(heading)], axis=1) * speed / 30.0
    return np.array([320.0, 256.0]) + rng.uniform(-0.5, 0.5, 2) + np.cumsum(steps, axis=0)


def _boxes(rng: np.random.Generator, frames: int) -> np.ndarray:
    return np.repeat(rng.uniform(2, 30, (1, 2)), frames, axis=0) + np.linspace(0, 3, frames)[
        :, None]


def test_exact_labels_are_the_track():
    rng = np.random.default_rng(0)
    track = _moving_track(rng)
    labels = label_track(track, rng, fps=30, style='exact')
    np.testing.assert_array_equal(labels.center_uv, track)
    assert labels.style == 'exact'


def test_rounded_labels_are_integer_or_half_integer_within_half_a_pixel():
    for seed in range(20):
        rng = np.random.default_rng(seed)
        track = _moving_track(rng)
        boxes = _boxes(rng, len(track))
        labels = label_track(track, rng, fps=30, style='rounded', box_wh_px=boxes)
        assert np.all(np.abs(labels.center_uv - track) <= 0.5 + 1e-12)
        evidence = measure_style_evidence(labels.center_uv)
        assert evidence.half_integer_fraction == 1.0
        # the box corners and sizes are whole pixels, the centre is corner + size / 2
        corner = labels.center_uv - labels.box_wh_px / 2
        np.testing.assert_array_equal(corner, np.round(corner))
        np.testing.assert_array_equal(labels.box_wh_px, np.round(labels.box_wh_px))
        assert np.all(labels.box_wh_px >= 1)
    # without box sizes: a constant integer box per track
    labels = label_track(_moving_track(rng), rng, fps=30, style='rounded')
    assert np.unique(labels.box_wh_px).size == 1


@pytest.mark.parametrize('p', [0.15, 0.3, 0.45, 0.65])
def test_held_labels_give_zero_steps_at_the_documented_rate(p):
    style = HeldStyle(hold_probability=(p, p), max_run_frames=6)
    config = LabelStyleConfig(held=style)
    rng = np.random.default_rng(1)
    track = _moving_track(rng, frames=20000)
    labels = label_track(track, rng, fps=30, style='held', config=config)
    evidence = measure_style_evidence(labels.center_uv)
    expected = expected_zero_step_fraction(p, 6)
    assert abs(evidence.zero_step_fraction - expected) < 0.02
    # every label is a truth of the same or an earlier frame, runs at most 6 frames long
    moved = np.any(np.diff(labels.center_uv, axis=0) != 0, axis=1)
    run_starts = np.flatnonzero(np.concatenate([[True], moved]))
    assert np.max(np.diff(np.append(run_starts, len(track)))) <= 6
    np.testing.assert_array_equal(labels.center_uv[run_starts], track[run_starts])


def test_the_default_held_range_reaches_15_to_60_percent_zero_steps():
    style = HeldStyle()
    low = expected_zero_step_fraction(style.hold_probability[0], style.max_run_frames)
    high = expected_zero_step_fraction(style.hold_probability[1], style.max_run_frames)
    assert low <= 0.15 and high >= 0.6


def test_fps_conversion_duplicates_follow_the_pattern_of_the_two_rates():
    duplicate = duplicated_frames(60, 25.0, 30.0)
    # 25 -> 30 fps: every 5th source frame shown twice, one output frame in 6 a repeat
    np.testing.assert_array_equal(np.flatnonzero(duplicate), np.arange(1, 60, 6))
    assert duplicated_frames(3000, 29.97, 30.0).sum() == 3  # one repeat per 1000 frames
    for source in (15.0, 20.0, 24.0, 25.0):
        config = LabelStyleConfig(fps_converted=FpsConversionStyle(source_fps=(source,)))
        rng = np.random.default_rng(2)
        track = _moving_track(rng, frames=300)
        labels = label_track(track, rng, fps=30, style='fps_converted', config=config)
        zero = np.all(np.diff(labels.center_uv, axis=0) == 0, axis=1)
        np.testing.assert_array_equal(zero, duplicated_frames(300, source, 30.0)[1:])
        assert measure_style_evidence(labels.center_uv).zero_step_fraction == pytest.approx(
            1 - source / 30, abs=0.01)
        # the first frame of a source frame shows the truth at the source frame's time
        np.testing.assert_allclose(labels.center_uv[0], track[0])


def test_fps_conversion_needs_a_lower_source_rate():
    config = LabelStyleConfig(fps_converted=FpsConversionStyle(source_fps=(30.0,)))
    with pytest.raises(ConfigError, match='below the track rate'):
        label_track(np.zeros((5, 2)), np.random.default_rng(0), fps=30, style='fps_converted',
                    config=config)


@pytest.mark.parametrize('interval', [1, 3, 7, 10])
def test_keyframed_labels_equal_the_truth_at_key_frames_and_are_linear_between(interval):
    config = LabelStyleConfig(keyframed=KeyframeStyle(interval_frames=(interval, interval)))
    rng = np.random.default_rng(3)
    track = _moving_track(rng, frames=203)
    labels = label_track(track, rng, fps=30, style='keyframed', config=config)
    key = keyframe_mask(len(track), interval)
    keys = np.flatnonzero(key)
    np.testing.assert_array_equal(labels.center_uv[key], track[key])
    for start, end in itertools.pairwise(keys):
        segment = labels.center_uv[start:end + 1]
        fraction = (np.arange(end - start + 1) / (end - start))[:, None]
        np.testing.assert_allclose(segment, track[start] + fraction * (track[end] - track[start]),
                                   atol=1e-9)


def test_slow_labels_have_the_requested_median_step():
    for seed in range(30):
        rng = np.random.default_rng(seed)
        track = _moving_track(rng)
        labels = label_track(track, rng, fps=30, style='slow')
        median = measure_style_evidence(labels.center_uv).median_step_px
        assert 0.2 - 1e-9 <= median <= 2.0 + 1e-9
        np.testing.assert_array_equal(labels.center_uv[0], track[0])
    # a track already slower than the drawn median step keeps its motion
    config = LabelStyleConfig(slow=SlowStyle(median_step_px=(5.0, 5.0)))
    slow = np.cumsum(np.full((50, 2), 0.1), axis=0)
    labels = label_track(slow, rng, fps=30, style='slow', config=config)
    np.testing.assert_array_equal(labels.center_uv, slow)


@pytest.mark.parametrize('tau', [0.0, 1.0, 4.0])
def test_detected_labels_are_off_by_the_drawn_fraction_of_the_box_with_its_correlation(tau):
    fraction = 0.03
    config = LabelStyleConfig(detected=DetectedStyle(noise_fraction=(fraction, fraction),
                                                     correlation_frames=(tau, tau)))
    rng = np.random.default_rng(4)
    track = _moving_track(rng, frames=40000)
    boxes = _boxes(rng, len(track))
    labels = label_track(track, rng, fps=30, style='detected', config=config, box_wh_px=boxes)
    assert labels.parameters == {'noise_fraction': pytest.approx(fraction),
                                 'correlation_frames': tau}
    np.testing.assert_array_equal(labels.box_wh_px, boxes)
    unit = (labels.center_uv - track) / (fraction * boxes)  # [F, 2] the unit error series
    np.testing.assert_allclose(unit.mean(axis=0), 0.0, atol=0.05)
    np.testing.assert_allclose(unit.std(axis=0), 1.0, atol=0.05)
    # lag-one autocorrelation exp(-1 / tau) on each axis (0: white), from the first frame on
    lag_one = [np.corrcoef(unit[:-1, j], unit[1:, j])[0, 1] for j in range(2)]
    np.testing.assert_allclose(lag_one, math.exp(-1 / tau) if tau else 0.0, atol=0.03)
    first = np.stack([label_track(track[:2], np.random.default_rng(s), fps=30,
                                  style='detected', config=config,
                                  box_wh_px=boxes[:2]).center_uv[0] for s in range(3000)])
    np.testing.assert_allclose(((first - track[0]) / (fraction * boxes[0])).std(axis=0), 1.0,
                               atol=0.06)


def test_detected_noise_is_log_uniform_in_its_range():
    drawn = [label_track(np.zeros((2, 2)), np.random.default_rng(s), fps=30, style='detected',
                         box_wh_px=np.ones((2, 2))).parameters['noise_fraction']
             for s in range(4000)]
    logs = np.log(drawn)
    low, high = DetectedStyle().noise_fraction
    assert np.log(low) <= logs.min() and logs.max() <= np.log(high)
    assert np.median(logs) == pytest.approx((np.log(low) + np.log(high)) / 2, abs=0.05)


def test_composed_styles_apply_each_part_in_order_with_its_own_draws():
    rng = np.random.default_rng(6)
    track = _moving_track(rng, frames=3000)
    boxes = _boxes(rng, len(track))
    composed = label_track(track, np.random.default_rng(8), fps=30, style='slow+held',
                           box_wh_px=boxes)
    # the same draws, part by part
    parts_rng = np.random.default_rng(8)
    slow = label_track(track, parts_rng, fps=30, style='slow', box_wh_px=boxes)
    held = label_track(slow.center_uv, parts_rng, fps=30, style='held',
                       box_wh_px=slow.box_wh_px)
    np.testing.assert_array_equal(composed.center_uv, held.center_uv)
    assert composed.style == 'slow+held'
    assert composed.parameters == {**slow.parameters, **held.parameters}
    evidence = measure_style_evidence(composed.center_uv)
    assert evidence.zero_step_fraction == pytest.approx(
        expected_zero_step_fraction(held.parameters['hold_probability'], 6), abs=0.03)
    # held then slow: the runs of identical labels survive the scaling
    reverse = label_track(track, rng, fps=30, style='held+slow', box_wh_px=boxes)
    assert measure_style_evidence(reverse.center_uv).zero_step_fraction > 0.1


@pytest.mark.parametrize('name', ['slow+', 'slow+slow', 'slow+mixture', 'slow+blurred'])
def test_a_bad_composition_is_a_one_line_config_error(name):
    with pytest.raises(ConfigError) as info:
        label_track(np.zeros((3, 2)), np.random.default_rng(0), fps=30, style=name)
    assert '\n' not in str(info.value) and 'joined by' in str(info.value)


@pytest.mark.parametrize('style', [*STYLES, 'mixture', 'rounded+held', 'slow+detected+held'])
def test_every_style_is_reproducible_from_a_seed(style):
    track = _moving_track(np.random.default_rng(9))
    a = label_track(track, np.random.default_rng(5), fps=30, style=style)
    b = label_track(track, np.random.default_rng(5), fps=30, style=style)
    np.testing.assert_array_equal(a.center_uv, b.center_uv)
    np.testing.assert_array_equal(a.box_wh_px, b.box_wh_px)
    assert a.style == b.style and a.center_uv.shape == track.shape


def test_the_mixture_draws_every_style_with_its_weight():
    weights = MixtureWeights(exact=1, rounded=2, held=3, fps_converted=1, keyframed=2, slow=1,
                             detected=2)
    rng = np.random.default_rng(11)
    draws = 2000
    counts = {name: 0 for name in STYLES}
    for _ in range(draws):
        counts[draw_style(rng, weights)] += 1
    for name, p in zip(STYLES, weights.probabilities(), strict=True):
        bound = 5 * math.sqrt(draws * p * (1 - p))  # a loose binomial bound
        assert abs(counts[name] - draws * p) <= bound, (name, counts[name], draws * p)
    only_held = with_weights(LabelStyleConfig(), exact=0, rounded=0, fps_converted=0,
                             keyframed=0, slow=0, detected=0)
    rng = np.random.default_rng(0)
    assert {label_track(np.zeros((3, 2)), rng, fps=30, config=only_held).style
            for _ in range(20)} == {'held'}


def test_the_evidence_of_a_track():
    track = np.array([[0.0, 0.0], [0.0, 0.0], [1.5, 2.0], [np.nan, np.nan], [4.25, 2.0]])
    evidence = measure_style_evidence(track)
    assert evidence.zero_step_fraction == 0.5  # two steps between present frames
    assert evidence.integer_fraction == 6 / 8  # 8 coordinates of present frames
    assert evidence.half_integer_fraction == 7 / 8
    assert evidence.median_step_px == pytest.approx(1.25)


@pytest.mark.parametrize('make', [
    lambda: RoundedStyle(box_px=(0, 3)),
    lambda: RoundedStyle(rounding='floor'),
    lambda: HeldStyle(hold_probability=(0.5, 1.0)),
    lambda: HeldStyle(max_run_frames=0),
    lambda: FpsConversionStyle(source_fps=()),
    lambda: KeyframeStyle(interval_frames=(0, 3)),
    lambda: SlowStyle(median_step_px=(0.0, 1.0)),
    lambda: DetectedStyle(noise_fraction=(0.0, 0.1)),
    lambda: DetectedStyle(correlation_frames=(-1.0, 2.0)),
    lambda: MixtureWeights(exact=0, rounded=0, held=0, fps_converted=0, keyframed=0, slow=0,
                           detected=0),
    lambda: MixtureWeights(held=-1),
])
def test_bad_parameters_are_one_line_config_errors(make):
    with pytest.raises(ConfigError) as info:
        make()
    assert '\n' not in str(info.value)


def test_bad_input_is_a_config_error():
    rng = np.random.default_rng(0)
    with pytest.raises(ConfigError, match='unknown label style'):
        label_track(np.zeros((3, 2)), rng, fps=30, style='blurred')
    with pytest.raises(ConfigError, match='finite'):
        label_track(np.full((3, 2), np.nan), rng, fps=30, style='exact')
    with pytest.raises(ConfigError, match='fps'):
        label_track(np.zeros((3, 2)), rng, fps=0, style='exact')


def _digest(labels: LabelTrack) -> str:
    return digest(labels.center_uv, labels.box_wh_px, repr(sorted(labels.parameters.items())))


#: Digests of ``label_track`` of one moving track with ``default_rng(5)`` per style, with the
#: given box sizes and with drawn ones: a style's labels of a seed never change.
_PINNED = {
    'exact': ('646a2b6d3f558a58', '49356255073d7f27'),
    'rounded': ('ce138a798f3b4291', '760ca1cec2356d90'),
    'held': ('5ad7b4f36aff6df0', '12b050967f81288a'),
    'fps_converted': ('9f8ae8b965cdbeda', '487f0af0502e6003'),
    'keyframed': ('bbaa8c01c653af3d', '2d42dfaeb5206ef5'),
    'slow': ('7d54b23416549e17', 'a805bf9e902f92b4'),
    'detected': ('36a9d7e9b1607766', '7afee1d72d5c0d1b'),
    'slow+held': ('8206f53ac3224d66', '92eebdc1feb49530'),
    'slow+detected+held': ('9a9ad56d12db9ff5', '2de2f4b963efc4ae'),
    'fps_converted+rounded': ('9f2073177f0b01dc', '34bd816fe81ba272'),
    'mixture': ('1cdf7b623cb6df40', 'd83bc6b2ddf8e20c'),
}


def test_half_pixel_rounding_rounds_the_centres_and_keeps_the_sizes():
    track = _moving_track(np.random.default_rng(3))
    boxes = np.random.default_rng(4).uniform(2.0, 20.0, track.shape)
    config = LabelStyleConfig(rounded=RoundedStyle(rounding='centre_half_px'))
    labels = label_track(track, np.random.default_rng(0), fps=30, style='rounded',
                         config=config, box_wh_px=boxes)
    np.testing.assert_array_equal(labels.box_wh_px, boxes)
    assert measure_style_evidence(labels.center_uv).half_integer_fraction == 1.0
    assert np.abs(labels.center_uv - track).max() <= 0.25


@pytest.mark.parametrize('style', list(_PINNED))
def test_the_labels_of_a_seed_are_pinned(style):
    track = _moving_track(np.random.default_rng(0))
    track[150:190] = track[150]  # a stop of 40 frames
    boxes = np.abs(np.random.default_rng(1).normal(12.0, 4.0, track.shape)) + 1.0
    given = label_track(track, np.random.default_rng(5), fps=30.0, style=style,
                        box_wh_px=boxes)
    drawn = label_track(track, np.random.default_rng(5), fps=30.0, style=style)
    assert (_digest(given), _digest(drawn)) == _PINNED[style]
