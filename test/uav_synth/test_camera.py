"""Tests of the pinhole camera: pose construction, projection, distortion, frustum sampling."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from uav_common.errors import ConfigError
from uav_common.sensors import ANTI_UAV_EO_INTRINSICS, ANTI_UAV_IR_INTRINSICS, Intrinsics
from uav_synth.camera import (
    PAPER_INTRINSICS,
    Camera,
    in_frustum,
    project_world,
    rotation_from_heading_inclination,
    sample_in_frustum,
)


def test_paper_and_sensor_presets():
    assert (PAPER_INTRINSICS.width_px, PAPER_INTRINSICS.height_px) == (1176, 640)
    assert PAPER_INTRINSICS.fx_px == PAPER_INTRINSICS.fy_px == 1240.0
    assert (PAPER_INTRINSICS.cx_px, PAPER_INTRINSICS.cy_px) == (579.0, 212.0)
    assert (ANTI_UAV_IR_INTRINSICS.width_px, ANTI_UAV_IR_INTRINSICS.height_px) == (640, 512)
    assert (ANTI_UAV_EO_INTRINSICS.width_px, ANTI_UAV_EO_INTRINSICS.height_px) == (1920, 1080)
    for intr in (PAPER_INTRINSICS, ANTI_UAV_IR_INTRINSICS, ANTI_UAV_EO_INTRINSICS):
        assert 30.0 < intr.horizontal_fov_deg < 70.0


@pytest.mark.parametrize(('field', 'value'), [('fx_px', 0.0), ('fy_px', -5.0),
                                              ('width_px', 0), ('cx_px', float('nan'))])
def test_invalid_intrinsics_name_the_field(field, value):
    kwargs = {field: value}
    with pytest.raises(ConfigError, match=field):
        Intrinsics(**kwargs)


def test_intrinsics_array_round_trip():
    intr = Intrinsics(640, 480, 500.0, 510.0, 320.5, 240.5, (0.1, -0.02, 0.001, 0.002, 0.003))
    assert Intrinsics.from_array(intr.as_array()) == intr


@pytest.mark.parametrize(('heading_deg', 'inclination_deg'), [(0, 0), (37, 15), (-120, 20),
                                                              (200, -5)])
def test_rotation_is_proper_and_axes_are_optical(heading_deg, inclination_deg):
    psi, theta = np.radians(heading_deg), np.radians(inclination_deg)
    R = rotation_from_heading_inclination(psi, theta)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    forward = R[:, 2]
    np.testing.assert_allclose(forward, [np.cos(theta) * np.cos(psi),
                                         np.cos(theta) * np.sin(psi), np.sin(theta)], atol=1e-12)
    assert R[2, 0] == pytest.approx(0.0)  # no roll: the image x axis stays horizontal
    assert R[2, 1] < 0  # image y (down) points down in the world


def test_point_on_optical_axis_projects_to_principal_point():
    cam = Camera.from_height_inclination(PAPER_INTRINSICS, height_m=1.5,
                                         inclination_rad=np.radians(15), heading_rad=0.3)
    points = cam.position_world + np.outer([5.0, 20.0], cam.rotation_world_from_camera[:, 2])
    uv, visible = cam.project(points)
    np.testing.assert_allclose(uv, [[579.0, 212.0]] * 2, atol=1e-9)
    assert visible.all()


def test_projection_matches_k_matrix_and_marks_behind_and_outside():
    cam = Camera.from_height_inclination(PAPER_INTRINSICS, height_m=1.0,
                                         inclination_rad=0.1, heading_rad=-0.4)
    rng = np.random.default_rng(1)
    points_cam = np.column_stack([rng.uniform(-8, 8, 50), rng.uniform(-4, 4, 50),
                                  rng.uniform(-20, 30, 50)])
    points_world = points_cam @ cam.rotation_world_from_camera.T + cam.position_world
    uv, visible = cam.project(points_world)
    front = points_cam[:, 2] > 0
    expected = (PAPER_INTRINSICS.matrix @ (points_cam / points_cam[:, 2:3]).T).T[:, :2]
    np.testing.assert_allclose(uv[front], expected[front], rtol=1e-9)
    assert np.isnan(uv[~front]).all()
    inside = ((expected[:, 0] >= 0) & (expected[:, 0] < 1176) & (expected[:, 1] >= 0)
              & (expected[:, 1] < 640))
    np.testing.assert_array_equal(visible, front & inside)
    assert (~front).any() and (front & ~inside).any() and visible.any()


def _opencv_reference(x, y, k1, k2, p1, p2, k3):
    """The documented OpenCV / ROS plumb_bob model, written out per point."""
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
    return (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)


def test_brown_conrady_distortion_matches_reference_model():
    coeffs = (-0.12, 0.03, 0.001, -0.002, 0.004)
    intr = Intrinsics(640, 512, 800.0, 805.0, 318.0, 260.0, coeffs)
    rng = np.random.default_rng(2)
    xy = rng.uniform(-0.35, 0.35, (40, 2))
    uv = intr.pixel_from_normalized(xy)
    for (x, y), (u, v) in zip(xy, uv, strict=True):
        xd, yd = _opencv_reference(x, y, *coeffs)
        assert u == pytest.approx(800.0 * xd + 318.0, abs=1e-9)
        assert v == pytest.approx(805.0 * yd + 260.0, abs=1e-9)
    # The principal point is a fixed point of every distortion model.
    np.testing.assert_allclose(intr.pixel_from_normalized(np.zeros((1, 2))), [[318.0, 260.0]])


def test_far_outside_points_do_not_fold_into_image_under_distortion():
    # Strong barrel distortion folds back beyond r ~ 1.05: a point at x/z = 2 (63 deg
    # off-axis) maps to x_d = -0.4, inside the image, without the trust check.
    intr = Intrinsics(640, 512, 300.0, 300.0, 320.0, 256.0, (-0.3, 0.0, 0.0, 0.0, 0.0))
    points_cam = np.array([[2.0, 0.0, 1.0], [0.05, 0.0, 1.0]])
    uv, _, visible = project_world(intr, points_cam, np.zeros(3), np.eye(3))
    assert intr.in_image(uv[0:1])[0]  # the polynomial really does fold this point back
    np.testing.assert_array_equal(visible, [False, True])


def test_frustum_corners_project_to_image_corners_at_near_and_far_depth():
    cam = Camera.from_height_inclination(PAPER_INTRINSICS, height_m=2.0,
                                         inclination_rad=np.radians(12), heading_rad=1.0)
    corners = cam.frustum_corners(10.0, 30.0)  # [2, 4, 3]
    assert corners.shape == (2, 4, 3)
    depth = cam.to_camera(corners.reshape(-1, 3))[:, 2].reshape(2, 4)
    np.testing.assert_allclose(depth, [[10.0] * 4, [30.0] * 4])
    uv, _, _ = project_world(PAPER_INTRINSICS, corners.reshape(-1, 3), cam.position_world,
                             cam.rotation_world_from_camera)
    np.testing.assert_allclose(uv, np.tile([[0, 0], [1176, 0], [1176, 640], [0, 640]], (2, 1)),
                               atol=1e-7)


def test_frustum_samples_are_uniform_in_volume():
    rng = np.random.default_rng(3)
    near, far = 10.0, 30.0
    pts = sample_in_frustum(rng, PAPER_INTRINSICS, 20_000, near, far)
    assert in_frustum(PAPER_INTRINSICS, pts, near, far).all()
    # Depth density ~ d^2 (cross-section area grows quadratically with depth).
    cdf = lambda d: (np.clip(d, near, far) ** 3 - near ** 3) / (far ** 3 - near ** 3)  # noqa: E731
    assert stats.kstest(pts[:, 2], cdf).pvalue > 1e-3
    # Given the depth, the normalised image position is uniform over the image.
    u = PAPER_INTRINSICS.fx_px * pts[:, 0] / pts[:, 2] + PAPER_INTRINSICS.cx_px
    assert stats.kstest(u / 1176.0, 'uniform').pvalue > 1e-3
    # The volume check that does not rely on the construction: an equal-volume split of the
    # frustum by depth gets half of the points.
    d_half = np.cbrt((near ** 3 + far ** 3) / 2)
    assert np.mean(pts[:, 2] < d_half) == pytest.approx(0.5, abs=0.015)


def test_frustum_sampling_respects_margin_and_rejects_bad_depths():
    rng = np.random.default_rng(4)
    pts = sample_in_frustum(rng, PAPER_INTRINSICS, 2000, 10.0, 30.0, margin_px=50.0)
    uv, _, _ = project_world(PAPER_INTRINSICS, pts, np.zeros(3), np.eye(3))
    assert uv[:, 0].min() >= 50 and uv[:, 0].max() <= 1126
    assert uv[:, 1].min() >= 50 and uv[:, 1].max() <= 590
    with pytest.raises(ConfigError, match='far_m'):
        sample_in_frustum(rng, PAPER_INTRINSICS, 5, 30.0, 10.0)


def test_per_frame_rotation_projection_equals_static_projection_per_frame():
    rng = np.random.default_rng(5)
    headings = rng.uniform(-1, 1, 20)
    R = rotation_from_heading_inclination(headings, 0.2)  # [20, 3, 3]
    points = rng.uniform(5, 15, (20, 3))
    position = np.array([0.0, 0.0, 1.5])
    uv, _, vis = project_world(PAPER_INTRINSICS, points, position, R)
    for k in range(20):
        uv_k, vis_k = Camera(PAPER_INTRINSICS, position, R[k]).project(points[k:k + 1])
        np.testing.assert_allclose(uv[k], uv_k[0], equal_nan=True)
        assert vis[k] == vis_k[0]
