"""Tests of sub-sequence cutting, alignment and prototype learning on constructed tracks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uav_common.errors import ConfigError
from uav_predict.analysis.prototypes import (
    PrototypeConfig,
    Prototypes,
    align,
    cut_subsequences,
    describe_shape,
    fit_prototypes,
)
from uav_predict.errors import UavPredictError

LENGTH = 20
KINDS = ('constant', 'curve (left)', 'curve (right)', 'acceleration', 'deceleration')


def make_track(kind: str, rng: np.random.Generator, *, length: int = LENGTH,
               noise_px: float = 0.2) -> np.ndarray:
    """``[length, 2]`` px track of one motion kind, random position, heading and speed."""
    t = np.arange(length - 1, dtype=float)
    speed = rng.uniform(2.0, 6.0)  # px/frame
    step = {
        'acceleration': speed * (0.5 + 0.1 * t),
        'deceleration': speed * (2.0 - 0.1 * t),
    }.get(kind, np.full(length - 1, speed))
    # In the image frame (v down) a decreasing heading angle turns left on screen.
    turn = {'curve (left)': -1.0, 'curve (right)': 1.0}.get(kind, 0.0) * math.radians(6.0)
    heading = rng.uniform(-math.pi, math.pi) + turn * t
    steps = np.stack([step * np.cos(heading), step * np.sin(heading)], axis=1)
    track = np.concatenate([[[0.0, 0.0]], np.cumsum(steps, axis=0)])
    return track + rng.uniform(0.0, 600.0, 2) + rng.normal(0.0, noise_px, track.shape)


def mixture(rng: np.random.Generator, per_kind: int = 150) -> tuple[np.ndarray, np.ndarray]:
    tracks = [make_track(k, rng) for k in KINDS for _ in range(per_kind)]
    kind = np.repeat(np.arange(len(KINDS)), per_kind)
    return np.array(tracks), kind


def random_rigid(points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    angle = rng.uniform(-math.pi, math.pi)
    rotation = np.array([[math.cos(angle), -math.sin(angle)],
                         [math.sin(angle), math.cos(angle)]])
    return points @ rotation.T + rng.uniform(-1000.0, 1000.0, 2)


def test_five_motion_kinds_land_on_matching_distinct_prototypes() -> None:
    samples, kind = mixture(np.random.default_rng(3))
    aligned = align(samples)
    prototypes = fit_prototypes(aligned, PrototypeConfig(prototypes=5),
                                rng=np.random.default_rng(0))
    assignment = prototypes.assign(aligned)
    labels = prototypes.labels()
    modal = []
    for k, name in enumerate(KINDS):
        counts = np.bincount(assignment[kind == k], minlength=5)
        winner = int(counts.argmax())
        share = counts[winner] / counts.sum()
        assert share >= 0.95, f'{name}: only {share:.0%} on prototype {winner} ({counts})'
        assert labels[winner] == name, f'{name} landed on a prototype labelled {labels[winner]}'
        modal.append(winner)
    pairs = dict(zip(KINDS, modal, strict=True))
    assert len(set(modal)) == len(KINDS), f'kinds share prototypes: {pairs}'


def test_fit_is_reproducible_from_the_generator_seed() -> None:
    samples, _ = mixture(np.random.default_rng(5), per_kind=40)
    aligned = align(samples)
    config = PrototypeConfig(prototypes=4, restarts=1, epochs=3)
    a = fit_prototypes(aligned, config, rng=np.random.default_rng(11))
    b = fit_prototypes(aligned, config, rng=np.random.default_rng(11))
    np.testing.assert_array_equal(a.points, b.points)


def test_prototypes_are_ordered_by_share_and_shares_sum_to_one() -> None:
    samples, _ = mixture(np.random.default_rng(6), per_kind=60)
    aligned = align(samples)
    prototypes = fit_prototypes(aligned, PrototypeConfig(prototypes=6),
                                rng=np.random.default_rng(1))
    shares = prototypes.shares(prototypes.assign(aligned))
    assert shares.sum() == pytest.approx(1.0)
    assert np.all(np.diff(shares) <= 1e-12), shares


def test_as_many_prototypes_as_distinct_samples_quantise_exactly() -> None:
    rng = np.random.default_rng(2)
    distinct = align(np.array([make_track(k, rng, noise_px=0.0) for k in KINDS[:3]]))
    repeated = np.repeat(distinct.points, 50, axis=0)
    prototypes = fit_prototypes(repeated, PrototypeConfig(prototypes=3),
                                rng=np.random.default_rng(0))
    assert prototypes.quantisation_error == pytest.approx(0.0, abs=1e-12)


def test_alignment_is_invariant_to_translation_and_rotation() -> None:
    rng = np.random.default_rng(7)
    samples = np.array([make_track(k, rng) for k in KINDS])
    moved = np.array([random_rigid(s, rng) for s in samples])
    for scale in ('path_length', 'chord', 'none'):
        a, b = align(samples, scale=scale), align(moved, scale=scale)
        np.testing.assert_allclose(a.points, b.points, atol=1e-9, err_msg=scale)
        np.testing.assert_allclose(a.scale_px, b.scale_px, rtol=1e-9, err_msg=scale)


def test_aligned_samples_start_at_origin_and_end_on_positive_x() -> None:
    rng = np.random.default_rng(8)
    samples = np.array([random_rigid(make_track(k, rng), rng) for k in KINDS * 4])
    aligned = align(samples)
    np.testing.assert_allclose(aligned.points[:, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(aligned.points[:, -1, 1], 0.0, atol=1e-9)
    assert np.all(aligned.points[:, -1, 0] > 0)


def test_path_length_normalisation_gives_unit_path_and_keeps_raw_scale() -> None:
    rng = np.random.default_rng(9)
    samples = np.array([make_track(k, rng) for k in KINDS])
    aligned = align(samples, scale='path_length', min_scale_px=1.0)
    path = np.linalg.norm(np.diff(aligned.points, axis=1), axis=2).sum(axis=1)
    np.testing.assert_allclose(path, 1.0, rtol=1e-9)
    raw = np.linalg.norm(np.diff(samples, axis=1), axis=2).sum(axis=1)
    np.testing.assert_allclose(aligned.scale_px, raw, rtol=1e-12)


def test_chord_normalisation_puts_the_last_point_at_one() -> None:
    rng = np.random.default_rng(10)
    samples = np.array([make_track(k, rng) for k in KINDS])
    aligned = align(samples, scale='chord', min_scale_px=1.0)
    np.testing.assert_allclose(aligned.points[:, -1], [[1.0, 0.0]] * len(KINDS), atol=1e-9)


def test_scaling_changes_only_the_raw_scale_above_the_clamp() -> None:
    rng = np.random.default_rng(12)
    samples = np.array([make_track(k, rng) for k in KINDS])  # path lengths >= ~40 px
    base, bigger = align(samples, min_scale_px=5.0), align(3.0 * samples, min_scale_px=5.0)
    np.testing.assert_allclose(base.points, bigger.points, atol=1e-12)
    np.testing.assert_allclose(bigger.scale_px, 3.0 * base.scale_px, rtol=1e-12)


def test_scale_clamp_keeps_near_stationary_samples_small() -> None:
    rng = np.random.default_rng(13)
    track = make_track('constant', rng, noise_px=0.0)
    tiny = track[0] + (track - track[0]) * (1.0 / np.linalg.norm(np.diff(track, axis=0),
                                                                 axis=1).sum())  # 1 px path
    aligned = align(tiny[None], min_scale_px=5.0)
    assert aligned.divisor_px[0] == 5.0
    assert aligned.scale_px[0] == pytest.approx(1.0)
    path = np.linalg.norm(np.diff(aligned.points[0], axis=0), axis=1).sum()
    assert path == pytest.approx(0.2)
    assert describe_shape(aligned.points[0]) == 'near-stationary'


def test_no_scale_keeps_pixels() -> None:
    rng = np.random.default_rng(14)
    samples = np.array([make_track(k, rng) for k in KINDS])
    aligned = align(samples, scale='none')
    np.testing.assert_allclose(np.linalg.norm(aligned.points[:, -1], axis=1),
                               np.linalg.norm(samples[:, -1] - samples[:, 0], axis=1))
    np.testing.assert_array_equal(aligned.divisor_px, 1.0)


def test_cut_subsequences_windows_and_skips_short_tracks() -> None:
    long_track = np.stack([np.arange(47.0), np.zeros(47)], axis=1)
    short = np.zeros((19, 2))
    cut = cut_subsequences([short, long_track], length=20, stride=5)
    assert len(cut) == 6  # starts 0, 5, ..., 25 (25 + 20 <= 47)
    np.testing.assert_array_equal(cut.track, 1)
    np.testing.assert_array_equal(cut.start_frame, [0, 5, 10, 15, 20, 25])
    np.testing.assert_array_equal(cut.points_px[2], long_track[10:30])


def test_cut_rejects_nan_tracks_by_index() -> None:
    bad = np.zeros((30, 2))
    bad[4] = np.nan
    with pytest.raises(UavPredictError, match='track 1'):
        cut_subsequences([np.zeros((30, 2)), bad])


def test_align_rejects_nan_and_bad_shapes() -> None:
    with pytest.raises(UavPredictError, match='NaN'):
        align(np.full((2, 20, 2), np.nan))
    with pytest.raises(UavPredictError, match='shape'):
        align(np.zeros((20, 2)))
    with pytest.raises(UavPredictError, match='scale'):
        align(np.zeros((1, 20, 2)), scale='bogus')


def test_too_few_samples_for_the_prototypes_is_a_clear_error() -> None:
    samples = align(np.array([make_track('constant', np.random.default_rng(0))] * 3))
    with pytest.raises(UavPredictError, match='too few'):
        fit_prototypes(samples, PrototypeConfig(prototypes=8), rng=np.random.default_rng(0))


def test_assign_rejects_mismatched_lengths() -> None:
    prototypes = Prototypes(points=np.zeros((2, 20, 2)), quantisation_error=0.0)
    with pytest.raises(UavPredictError, match='do not match'):
        prototypes.assign(np.zeros((5, 12, 2)))


@pytest.mark.parametrize(('field', 'value'), [
    ('prototypes', 0), ('length', 2), ('stride', 0), ('scale', 'area'),
    ('min_scale_px', float('nan')), ('learning_rate_start', 1.5), ('learning_rate_end', 0.9),
])
def test_invalid_config_names_the_field(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field):
        PrototypeConfig(**{field: value})
