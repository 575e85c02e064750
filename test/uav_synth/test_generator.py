"""Tests of the generator: reproducibility, the sanity checks, the scene options end to end."""

from __future__ import annotations

import numpy as np
import pytest
from synth_presets import paper_config

import uav_synth.pipeline.batch as batch_module
from uav_common.configuration import from_mapping
from uav_common.errors import ConfigError
from uav_synth.camera import project_world
from uav_synth.dataset import TrajectoryRecord
from uav_synth.errors import SolverError
from uav_synth.pipeline import (
    REJECTION_REASONS,
    ChecksConfig,
    GenerationError,
    Rejection,
    SynthConfig,
    generate,
    generate_batch,
    generate_one,
)


def _config(**sections) -> SynthConfig:
    return paper_config(**sections)


def _assert_records_equal(a: TrajectoryRecord, b: TrajectoryRecord) -> None:
    assert a.index == b.index and a.fps == b.fps
    for name in ('track_uv', 'points_world', 'camera_rotation_world_from_camera',
                 'waypoints_world', 'segment_times_s', 'yaw_rad'):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def _assert_consistent(record: TrajectoryRecord, checks: ChecksConfig) -> None:
    """Properties every accepted record has, whatever the scene options."""
    T = record.frames
    assert checks.min_frames <= T <= checks.max_frames
    np.testing.assert_allclose(record.stamps_s, np.arange(T) / record.fps)
    intr = record.intrinsics
    assert intr.in_image(record.track_uv).all()
    steps = np.linalg.norm(np.diff(record.track_uv, axis=0), axis=1)
    assert steps.max() <= checks.max_step_px
    # The stored track is the projection of the stored 3D points through the stored camera
    # (the track is float64, the world data float32: a few 1e-5 px apart).
    uv, _, visible = project_world(intr, record.points_world, record.camera_position_world[0],
                                   record.camera_rotation_world_from_camera)
    assert visible.all()
    np.testing.assert_allclose(uv, record.track_uv, atol=1e-3)
    R = record.camera_rotation_world_from_camera
    np.testing.assert_allclose(np.einsum('tji,tjk->tik', R, R), np.broadcast_to(np.eye(3),
                                                                               R.shape),
                               atol=1e-6)
    np.testing.assert_allclose(record.segment_times_s.sum() >= record.time_offset_s, True)


def test_same_seed_same_records_and_independent_of_workers_and_chunks():
    config = paper_config()
    one = generate(config, 12, 3, workers=1)
    two = generate(config, 12, 3, workers=2, chunk_size=5)
    assert [r.index for r in one.records] == [r.index for r in two.records]
    assert one.candidates == two.candidates and one.rejections == two.rejections
    for a, b in zip(one.records, two.records, strict=True):
        _assert_records_equal(a, b)
    other = generate(config, 12, 4)
    assert not np.array_equal(other.records[0].track_uv, one.records[0].track_uv)


def test_candidate_is_reproducible_from_index_and_seed():
    result = generate(paper_config(), 5, 11)
    record = result.records[-1]
    again = generate_one(paper_config(), 11, record.index)
    assert isinstance(again, TrajectoryRecord)
    _assert_records_equal(record, again)


def test_paper_default_records_pass_the_checks_and_match_the_plan():
    config = paper_config()
    result = generate(config, 25, 0)
    assert result.candidates == 25 + sum(result.rejections.values())
    assert set(result.rejections) <= set(REJECTION_REASONS)
    for record in result.records:
        _assert_consistent(record, config.checks)
        assert 10.0 <= record.fps <= 20.0 and 1.0 <= record.speed_mps <= 8.0
        assert 3 <= len(record.waypoints_world) <= 7
        assert record.time_offset_s == 0.0 and record.planned_points_world is None
        # Rest-to-rest: the flight starts exactly at the first waypoint, and the first frame
        # step is far slower than the nominal speed (it starts from hover).
        np.testing.assert_allclose(record.points_world[0], record.waypoints_world[0],
                                   atol=1e-9)
        first_speed = np.linalg.norm(record.points_world[1] - record.points_world[0]) * \
            record.fps
        assert first_speed < 0.5 * record.speed_mps
        height = record.camera_position_world[0, 2]
        assert 1.0 <= height <= 2.0
        # Static camera: one rotation for every frame.
        R = record.camera_rotation_world_from_camera
        np.testing.assert_array_equal(R, np.broadcast_to(R[0], R.shape))


def test_continuous_flights_are_cut_mid_flight():
    config = _config(trajectory={'continuous': True, 'fps': [20, 60],
                                 'segment_speed_jitter': 0.2})
    result = generate(config, 10, 1)
    for record in result.records:
        _assert_consistent(record, config.checks)
        assert 10 <= len(record.waypoints_world) <= 30
        assert record.time_offset_s == pytest.approx(record.segment_times_s[0], abs=1e-9)
        speed = np.linalg.norm(record.points_world[1] - record.points_world[0]) * record.fps
        assert speed > 0.2  # already moving when first seen: no rest prior
        assert 20 <= record.fps <= 60


@pytest.mark.parametrize('mode', ['sinusoid', 'tracking'])
def test_moving_camera_records_store_per_frame_rotations(mode):
    config = _config(camera={'motion': {'mode': mode}})
    result = generate(config, 6, 2)
    moved = 0
    for record in result.records:
        _assert_consistent(record, config.checks)
        R = record.camera_rotation_world_from_camera
        moved += not np.allclose(R, R[0])
    assert moved >= 5


def test_moving_boundary_conditions_end_to_end():
    config = _config(trajectory={'start_velocity': 'sampled', 'end_velocity': 'free',
                                 'boundary_speed_mps': [3, 4]})
    result = generate(config, 6, 5)
    for record in result.records:
        _assert_consistent(record, config.checks)
        speed = np.linalg.norm(record.points_world[1] - record.points_world[0]) * record.fps
        assert speed > 1.0


def test_sensor_preset_flows_into_records():
    config = _config(camera={'sensor': 'anti_uav_ir'})
    result = generate(config, 4, 0)
    assert all(r.intrinsics.width_px == 640 for r in result.records)


def test_longest_run_policy_keeps_visible_part_of_flights_leaving_the_image():
    reject = generate(paper_config(), 20, 8)
    assert reject.rejections.get('left_image', 0) > 0
    config = _config(checks={'outside': 'longest_run'})
    keep = generate(config, 20, 8)
    assert keep.rejections.get('left_image', 0) < reject.rejections['left_image']
    for record in keep.records:
        _assert_consistent(record, config.checks)


def test_checks_count_rejection_reasons():
    config = _config(checks={'max_step_px': 20.0})
    result = generate(config, 5, 0, max_candidates=500)
    assert result.rejections['pixel_step'] > 0
    for record in result.records:
        assert np.linalg.norm(np.diff(record.track_uv, axis=0), axis=1).max() <= 20.0
    meta = result.metadata(0)
    assert meta['accepted'] == 5 and meta['candidates'] == result.candidates
    assert sum(meta['rejections'].values()) == result.candidates - 5


def test_impossible_checks_fail_clearly():
    config = _config(checks={'min_frames': 100_000, 'max_frames': 100_000})
    with pytest.raises(GenerationError, match=r'only 0 of 3 .*too_short=50'):
        generate(config, 3, 0, max_candidates=50)


def test_solver_failure_is_a_rejection_naming_index_and_seed(monkeypatch):
    # Fault injection: the real solver does not fail on paper-default problems, so the failure
    # path is exercised by making the planning step raise what the solver raises.
    def failing_plan(*args):
        msg = 'KKT system singular'
        raise SolverError(msg)

    monkeypatch.setattr(batch_module, 'plan_group', failing_plan)
    result = generate_one(paper_config(), 42, 7)
    assert isinstance(result, Rejection) and result.reason == 'solver_failed'
    assert 'index=7' in result.detail and 'seed=42' in result.detail
    with pytest.raises(GenerationError, match='solver_failed=20'):
        generate(paper_config(), 1, 42, max_candidates=20)


@pytest.mark.parametrize(('data', 'field'), [
    ({'checks': {'min_frames': 1}}, 'min_frames'),
    ({'checks': {'min_frames': 50, 'max_frames': 10}}, 'max_frames'),
    ({'checks': {'outside': 'clip'}}, 'outside'),
    ({'flight': 'teleport'}, 'flight'),
    ({'camera': {'near_m': 10, 'far_m': 10}}, 'far_m'),
    ({'bogus': 1}, 'bogus'),
])
def test_invalid_synth_config(data, field):
    with pytest.raises(ConfigError, match=field):
        from_mapping(SynthConfig, data)


def test_invalid_generate_arguments():
    with pytest.raises(ConfigError, match='workers'):
        generate(paper_config(), 1, 0, workers=0)
    with pytest.raises(ConfigError, match='count'):
        generate(paper_config(), -1, 0)


def test_optional_ground_check_rejects_flights_below_the_ground():
    config = _config(checks={'min_altitude_m': 0.5})
    result = generate(config, 10, 3)
    for record in result.records:
        assert record.points_world[:, 2].min() >= 0.5
    assert result.rejections.get('below_ground', 0) > 0


def test_pd_flight_seam_records_plan_and_flown_positions():
    config = _config(flight='pd')
    record = next(r for r in (generate_one(config, 0, i) for i in range(20))
                  if isinstance(r, TrajectoryRecord))
    _assert_consistent(record, config.checks)
    assert record.planned_points_world is not None
    error = record.tracking_error_m
    assert error is not None and 0.0 < error.max() < 0.5


_BATCH_CONFIGS = [
    {},
    {'trajectory': {'continuous': True, 'fps': [20, 60], 'segment_speed_jitter': 0.2}},
    {'camera': {'motion': {'mode': 'tracking'}}, 'checks': {'outside': 'longest_run'}},
    {'trajectory': {'start_velocity': 'sampled', 'end_velocity': 'free'},
     'checks': {'min_altitude_m': 0.5, 'max_step_px': 40.0}},
    {'camera': {'motion': {'mode': 'sinusoid'},
                # the paper camera with distortion (a partial intrinsics block is refused)
                'intrinsics': {'width_px': 1176, 'height_px': 640, 'fx_px': 1240.0,
                               'fy_px': 1240.0, 'cx_px': 579.0, 'cy_px': 212.0,
                               'distortion': [-0.2, 0.05, 0.001, 0.001, 0.0]}}},
]


@pytest.mark.parametrize('sections', _BATCH_CONFIGS)
def test_every_accepted_track_passes_every_check_and_rejections_are_named(sections):
    config = _config(**sections)
    batch = generate_batch(config, 5, range(60))
    accepted = [r for r in batch if isinstance(r, TrajectoryRecord)]
    assert len(accepted) >= 5
    for index, got in enumerate(batch):
        assert got.index == index and got.seed == 5
        if isinstance(got, Rejection):
            assert got.reason in REJECTION_REASONS and got.detail
            continue
        _assert_consistent(got, config.checks)
        if config.checks.min_altitude_m is not None:
            assert got.points_world[:, 2].min() >= config.checks.min_altitude_m
        # The kept frames lie on the plan: the first one at time_offset_s into the flight.
        breakpoints = np.concatenate([[0.0], np.cumsum(got.segment_times_s)])
        assert 0.0 <= got.time_offset_s <= breakpoints[-1] - (got.frames - 1) / got.fps + 1e-9


def test_a_sampled_boundary_speed_of_zero_is_a_rest_condition():
    config = _config(trajectory={'start_velocity': 'sampled', 'end_velocity': 'sampled',
                                 'boundary_speed_mps': [0.0, 0.0]},
                     checks={'outside': 'longest_run'})
    records = [r for r in generate_batch(config, 2, range(30))
               if isinstance(r, TrajectoryRecord) and r.time_offset_s == 0.0]
    assert records
    for record in records:
        np.testing.assert_allclose(record.points_world[0], record.waypoints_world[0],
                                   atol=1e-9)
        first_speed = np.linalg.norm(record.points_world[1] - record.points_world[0]) * \
            record.fps
        assert first_speed < 0.5 * record.speed_mps


@pytest.mark.parametrize('sections', _BATCH_CONFIGS[:2])
def test_batched_results_do_not_depend_on_the_batch_composition(sections):
    config = _config(**sections)
    whole = generate_batch(config, 9, range(40))
    pieces = [r for start in range(0, 40, 7)
              for r in generate_batch(config, 9, range(start, min(start + 7, 40)))]
    singles = [generate_one(config, 9, i) for i in range(40)]
    backwards = generate_batch(config, 9, range(39, -1, -1))[::-1]
    for a, b, c, d in zip(whole, pieces, singles, backwards, strict=True):
        assert type(a) is type(d)
        if isinstance(a, Rejection):
            assert a == d
        else:
            _assert_records_equal(a, d)
        assert type(a) is type(b) is type(c)
        if isinstance(a, Rejection):
            assert a == b == c
        else:
            _assert_records_equal(a, b)
            _assert_records_equal(a, c)


@pytest.mark.parametrize('seed', [0, 7, 2**31 + 3, 2**32 + 5, 2**70 + 1])
def test_candidate_streams_are_the_seed_sequence_streams(seed):
    from uav_synth.pipeline.sampling import candidate_streams, seed_states

    indices = [*range(300), 2**32 - 1, 123_456_789]
    states = seed_states(seed, indices)
    for row, i in zip(states, indices, strict=True):
        want = np.random.SeedSequence([seed, i]).generate_state(4, np.uint64)
        np.testing.assert_array_equal(row, want, err_msg=f'index {i}')
    for rng, i in zip(candidate_streams(seed, indices[:30]), indices, strict=False):
        want = np.random.default_rng(np.random.SeedSequence([seed, i]))
        np.testing.assert_array_equal(rng.random(7), want.random(7))


@pytest.mark.parametrize('sections', [_BATCH_CONFIGS[0], {'trajectory': {'fps': [20.0, 60.0]}}])
def test_the_sparse_view_pass_accepts_and_rejects_as_checking_every_frame(sections, monkeypatch):
    """The first visibility pass (every VIEW_SAMPLE_EVERY-th frame) changes nothing but the
    work: with it sampling every frame (a full first pass) the same candidates are accepted,
    with the same bytes, and rejected, for the same reasons but the detail's frame counts."""
    config = _config(**sections)
    assert config.checks.outside == 'reject' and config.camera.motion.mode == 'static'
    sparse = generate_batch(config, 4, range(300))
    monkeypatch.setattr(batch_module, 'VIEW_SAMPLE_EVERY', 1)
    full = generate_batch(config, 4, range(300))
    accepted = [a for a in sparse if not isinstance(a, Rejection)]
    assert 20 <= len(accepted) <= 280
    reasons = 0
    for a, b in zip(sparse, full, strict=True):
        assert type(a) is type(b)
        if isinstance(a, Rejection):
            reasons += a.reason == b.reason
            assert a.reason in ('behind_camera', 'left_image') or a == b
        else:
            _assert_records_equal(a, b)
    assert reasons >= 0.95 * (len(sparse) - len(accepted))


def test_sparse_frame_sampling_gives_the_values_of_full_sampling():
    from uav_synth.pipeline.sampling import draw_candidates, group_geometry
    from uav_synth.pipeline.stages import flight_window, frame_tracks, plan_group

    config = _config()
    draws = draw_candidates(config, 3, range(40))
    members = [p for p, d in enumerate(draws) if d.waypoint_count == draws[0].waypoint_count]
    group = group_geometry(config, draws, members)
    t0, frames = flight_window(config, group)
    plans = plan_group(config, group)
    rows = np.arange(len(members))
    full = frame_tracks(config, group, draws, plans, rows, t0, frames)
    sparse = frame_tracks(config, group, draws, plans, rows, t0, frames, every=8)
    for j, (span_full, span_sparse) in enumerate(zip(full.spans(), sparse.spans(), strict=True)):
        np.testing.assert_array_equal(sparse.points_world[span_sparse],
                                      full.points_world[span_full][::8], err_msg=str(j))
        np.testing.assert_array_equal(sparse.t_s[span_sparse], full.t_s[span_full][::8])
    moving = _config(camera={'motion': {'mode': 'tracking'}})
    with pytest.raises(ValueError, match='moving camera'):
        frame_tracks(moving, group, draws, plans, rows, t0, frames, every=8)
