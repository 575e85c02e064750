"""Tests of scene sampling: the paper's distributions, the sim-to-real options, validation."""

from __future__ import annotations

import numpy as np
import pytest
from synth_presets import paper_camera, paper_trajectory

from uav_common.configuration import from_mapping
from uav_common.errors import ConfigError
from uav_common.sensors import ANTI_UAV_IR_INTRINSICS
from uav_synth.camera import in_frustum, project_world
from uav_synth.pipeline import SynthConfig
from uav_synth.pipeline.sampling import sample_scene
from uav_synth.scene_config import CameraConfig, TrajectoryConfig


def _scenes(camera=None, trajectory=None, n=200, seed=0):
    rng = np.random.default_rng(seed)
    config = SynthConfig(camera=camera or paper_camera(),
                         trajectory=trajectory or paper_trajectory())
    return [sample_scene(rng, config) for _ in range(n)]


def _to_cam(scene, points_world):
    return (points_world - scene.camera_position_world) @ scene.base_rotation_world_from_camera


def test_paper_defaults_are_sampled_within_their_ranges():
    scenes = _scenes()
    heights = np.array([s.camera_position_world[2] for s in scenes])
    incl = np.degrees([s.inclination_rad for s in scenes])
    counts = np.array([len(s.waypoints_world) for s in scenes])
    speeds = np.array([s.speed_mps for s in scenes])
    fps = np.array([s.fps for s in scenes])
    assert heights.min() >= 1.0 and heights.max() <= 2.0 and np.ptp(heights) > 0.8
    assert incl.min() >= 10.0 and incl.max() <= 20.0 and np.ptp(incl) > 8.0
    assert set(counts) == {3, 4, 5, 6, 7}
    assert speeds.min() >= 1.0 and speeds.max() <= 8.0
    assert fps.min() >= 10.0 and fps.max() <= 20.0
    for s in scenes:
        assert in_frustum(s.intrinsics, _to_cam(s, s.waypoints_world), 10.0, 30.0).all()
        np.testing.assert_array_equal(s.start_velocity_world, np.zeros(3))
        np.testing.assert_array_equal(s.end_velocity_world, np.zeros(3))
        np.testing.assert_array_equal(s.segment_speed_factor, 1.0)
        assert not s.cut_first_last and s.motion.mode == 'static'
        assert s.yaw_rad.shape == (len(s.waypoints_world),)


def test_same_generator_state_gives_the_same_scene():
    a = _scenes(n=3, seed=7)
    b = _scenes(n=3, seed=7)
    for sa, sb in zip(a, b, strict=True):
        np.testing.assert_array_equal(sa.waypoints_world, sb.waypoints_world)
        assert sa.fps == sb.fps


def test_sensor_preset_and_frame_rate_range():
    cam = paper_camera({'sensor': 'anti_uav_ir'})
    traj = paper_trajectory({'fps': [20, 60]})
    scenes = _scenes(cam, traj, n=100)
    assert all(s.intrinsics == ANTI_UAV_IR_INTRINSICS for s in scenes)
    fps = np.array([s.fps for s in scenes])
    assert fps.min() >= 20 and fps.max() <= 60 and fps.max() > 40


def test_continuous_flights_walk_smoothly_inside_the_frustum():
    traj = paper_trajectory({'continuous': True, 'segment_speed_jitter': 0.2})
    for s in _scenes(trajectory=traj, n=50):
        m = len(s.waypoints_world)
        assert 10 <= m <= 30 and s.cut_first_last
        assert in_frustum(s.intrinsics, _to_cam(s, s.waypoints_world), 10.0, 30.0).all()
        steps = np.linalg.norm(np.diff(s.waypoints_world, axis=0), axis=1)
        assert steps.max() <= 8.0 + 1e-9 and steps.min() > 0
        assert s.segment_speed_factor.shape == (m - 1,) and np.ptp(s.segment_speed_factor) > 0


@pytest.mark.parametrize('mode', ['free', 'sampled'])
def test_moving_boundary_conditions(mode):
    traj = paper_trajectory({'start_velocity': mode, 'end_velocity': mode,
                             'boundary_speed_mps': (2, 5)})
    for s in _scenes(trajectory=traj, n=30):
        if mode == 'free':
            assert s.start_velocity_world is None and s.end_velocity_world is None
        else:
            for v in (s.start_velocity_world, s.end_velocity_world):
                assert 2.0 - 1e-9 <= np.linalg.norm(v) <= 5.0 + 1e-9


def test_static_camera_keeps_its_pose():
    s = _scenes(n=1)[0]
    R = s.camera_rotations(np.arange(10) / s.fps, np.zeros((10, 3)))
    np.testing.assert_array_equal(R, np.broadcast_to(s.base_rotation_world_from_camera,
                                                     (10, 3, 3)))


def test_mixed_camera_draws_each_mode_with_its_weight():
    camera = paper_camera({'motion': dict(mode='mixed', mixture=(2.0, 1.0, 1.0))})
    modes = [s.motion.mode for s in _scenes(camera=camera, n=2000)]
    shares = {m: modes.count(m) / len(modes) for m in ('static', 'sinusoid', 'tracking')}
    assert shares['static'] == pytest.approx(0.5, abs=0.04)
    assert shares['sinusoid'] == pytest.approx(0.25, abs=0.04)
    assert shares['tracking'] == pytest.approx(0.25, abs=0.04)
    only_tracking = paper_camera({'motion': dict(mode='mixed', mixture=(0, 0, 1))})
    assert {s.motion.mode for s in _scenes(camera=only_tracking, n=50)} == {'tracking'}


def test_sinusoid_camera_starts_at_base_pose_and_stays_within_amplitude():
    cam = paper_camera({'motion': dict(mode='sinusoid', pan_amplitude_deg=(4, 5),
                                                 tilt_amplitude_deg=(2, 3), period_s=(2, 3))})
    s = _scenes(camera=cam, n=1)[0]
    t = np.linspace(0, 6, 200)
    R = s.camera_rotations(t, np.zeros((200, 3)))
    np.testing.assert_allclose(R[0], s.base_rotation_world_from_camera, atol=1e-12)
    forward = R[:, :, 2]
    heading = np.unwrap(np.arctan2(forward[:, 1], forward[:, 0]))
    tilt = np.arcsin(forward[:, 2])
    assert np.ptp(heading) > np.radians(3) and np.max(np.abs(heading - s.heading_rad)) <= 2 * (
        np.radians(5) + 1e-9)
    assert np.max(np.abs(tilt - s.inclination_rad)) <= 2 * (np.radians(3) + 1e-9)


def test_tracking_camera_turns_towards_the_target_with_lag():
    cam = paper_camera({'motion': dict(mode='tracking', tracking_lag_s=(0.5, 0.5))})
    s = _scenes(camera=cam, n=1)[0]
    T = int(5 * s.fps)
    # A target standing still off the optical axis: the camera must re-centre it.
    R0 = s.base_rotation_world_from_camera
    target = s.camera_position_world + 20 * (R0[:, 2] + 0.3 * R0[:, 0] - 0.1 * R0[:, 1])
    points = np.tile(target, (T, 1))
    R = s.camera_rotations(np.arange(T) / s.fps, points)
    uv, _, _ = project_world(s.intrinsics, points, s.camera_position_world, R)
    centre = np.array([s.intrinsics.cx_px, s.intrinsics.cy_px])
    err = np.linalg.norm(uv - centre, axis=1)
    np.testing.assert_allclose(R[0], R0, atol=1e-12)
    assert err[0] > 300 and err[-1] < 2.0
    assert np.all(np.diff(err) <= 1e-9)  # a first-order lag approaches without overshoot


def _ptz_scene(**motion):
    cam = paper_camera({'motion': dict(mode='ptz', **motion)})
    return _scenes(camera=cam, n=1)[0]


def _offset_deg(s, points, R):
    """Angle between each frame's optical axis and the camera-to-target direction, degrees."""
    rel = points - s.camera_position_world
    rel /= np.linalg.norm(rel, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.einsum('ti,ti->t', rel, R[:, :, 2]), -1, 1)))


def test_ptz_camera_holds_inside_the_dead_zone_and_recentres_outside_it():
    s = _ptz_scene(ptz_deadzone_deg=(3.0, 3.0), ptz_recentre_fraction=(0.2, 0.2),
                   ptz_rate_deg_s=(10.0, 10.0), ptz_rate_lag_s=(0.1, 0.1))
    R0 = s.base_rotation_world_from_camera
    T = int(8 * s.fps)
    t = np.arange(T) / s.fps
    # A target 30 m out crossing the view sideways at 1 m/s (about 1.9 deg/s, slower than the
    # slew rate): it drifts out of the dead zone, the camera catches it up, holds, and so on.
    start = s.camera_position_world + 30 * R0[:, 2]
    points = start + np.outer(t, R0[:, 0])
    R = s.camera_rotations(t, points)
    offset = _offset_deg(s, points, R)
    np.testing.assert_allclose(R[0], R0, atol=1e-12)
    rate = np.degrees(np.arccos(np.clip(np.einsum('ti,ti->t', R[1:, :, 2], R[:-1, :, 2]),
                                        -1, 1))) * s.fps  # deg/s of the optical axis
    assert offset.max() < 3.0 + 0.5  # never far outside the dead zone
    assert offset[: int(1.4 * s.fps)].max() < 3.0 and rate[: int(1.4 * s.fps)].max() < 1e-3
    moving = rate > 0.5
    assert moving.any() and (~moving[int(1.6 * s.fps):]).any()  # moves, then holds again
    assert rate.max() <= 10.0 + 1e-6  # the slew rate is a limit
    assert offset[1:][moving].min() <= 0.2 * 3.0 + 0.3  # moves end near the re-centre offset


def test_ptz_camera_slews_to_a_distant_target_and_stops_without_overshoot():
    s = _ptz_scene(ptz_deadzone_deg=(2.0, 2.0), ptz_recentre_fraction=(0.0, 0.0),
                   ptz_rate_deg_s=(15.0, 15.0), ptz_rate_lag_s=(0.05, 0.05))
    R0 = s.base_rotation_world_from_camera
    T = int(5 * s.fps)
    target = s.camera_position_world + 20 * (R0[:, 2] + 0.3 * R0[:, 0] - 0.1 * R0[:, 1])
    points = np.tile(target, (T, 1))
    R = s.camera_rotations(np.arange(T) / s.fps, points)
    offset = _offset_deg(s, points, R)
    assert offset[0] > 15 and offset[-1] < 0.5
    # Constant-rate slew: the offset shrinks by about rate / fps per frame in mid-move.
    mid = np.diff(offset)[int(0.3 * s.fps): int(0.8 * s.fps)]
    np.testing.assert_allclose(mid, -15.0 / s.fps, rtol=0.05)


def test_mixed_camera_with_four_weights_draws_ptz_and_three_weights_never_do():
    four = paper_camera({'motion': dict(mode='mixed', mixture=(1.0, 0.0, 0.0, 3.0))})
    modes = [s.motion.mode for s in _scenes(camera=four, n=1000)]
    assert modes.count('ptz') / len(modes) == pytest.approx(0.75, abs=0.05)
    assert set(modes) == {'static', 'ptz'}
    three = paper_camera({'motion': dict(mode='mixed', mixture=(1.0, 1.0, 1.0))})
    assert three.motion.mixture == (1.0, 1.0, 1.0, 0.0)
    assert 'ptz' not in {s.motion.mode for s in _scenes(camera=three, n=300)}


@pytest.mark.parametrize(('cls', 'data', 'field'), [
    (CameraConfig, {'near_m': 30.0, 'far_m': 10.0}, 'far_m'),
    (CameraConfig, {'near_m': 0.0}, 'near_m'),
    (CameraConfig, {'height_m': [2.0, 1.0]}, 'height_m'),
    (CameraConfig, {'sensor': 'kinect'}, 'sensor'),
    (CameraConfig, {'intrinsics': {'fx_px': -1.0}}, 'fx_px'),
    (CameraConfig, {'motion': {'mode': 'spin'}}, 'mode'),
    (TrajectoryConfig, {'fps': [0.0, 20.0]}, 'fps'),
    (TrajectoryConfig, {'fps': [20.0, 10.0]}, 'fps'),
    (TrajectoryConfig, {'waypoints': [1, 5]}, 'waypoints'),
    (TrajectoryConfig, {'speed_mps': [-1.0, 2.0]}, 'speed_mps'),
    (TrajectoryConfig, {'start_velocity': 'fast'}, 'start_velocity'),
    (TrajectoryConfig, {'wayponts': [3, 7]}, 'wayponts'),
    (CameraConfig, {'motion': {'lag': 1.0}}, 'motion.lag'),
    (CameraConfig, {'motion': {'mode': 'mixed', 'mixture': [1.0, -1.0, 1.0]}}, 'mixture'),
    (CameraConfig, {'motion': {'mode': 'mixed', 'mixture': [0.0, 0.0, 0.0]}}, 'mixture'),
    (CameraConfig, {'motion': {'mode': 'mixed', 'mixture': [1.0, 1.0]}}, 'mixture'),
    (CameraConfig, {'motion': {'ptz_deadzone_deg': [0.0, 2.0]}}, 'ptz_deadzone_deg'),
    (CameraConfig, {'motion': {'ptz_rate_deg_s': [5.0, 2.0]}}, 'ptz_rate_deg_s'),
])
def test_invalid_config_raises_config_error_naming_the_field(cls, data, field):
    with pytest.raises(ConfigError, match=field):
        from_mapping(cls, data)
