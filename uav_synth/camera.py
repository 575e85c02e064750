"""Pinhole camera with optional Brown-Conrady distortion, its pose, frustum and projection.

The intrinsics (:class:`~uav_common.sensors.Intrinsics`) and the real sensors' presets are
:mod:`uav_common.sensors`; this module adds the pose, the frustum and the projection.

Frames (see docs/CONVENTIONS.md): world is right-handed, z up, metres; the camera optical frame
has x right, y down, z forward (ROS optical convention); image coordinates ``(u, v)`` are pixels,
u right, v down, origin at the top-left pixel corner.

The pose is stored as ``rotation_world_from_camera`` (columns are the camera's x/y/z axes in
world coordinates) and ``position_world`` (the optical centre). A camera is built from the
quantities the paper samples: height above ground, inclination (pitch up from horizontal) and
heading (rotation about world z, 0 = looking along world +x, counter-clockwise positive).

The viewing frustum is bounded by the planes at depth ``near_m`` and ``far_m`` along the
optical axis. :func:`sample_in_frustum` draws points uniformly in its volume by inverse-CDF in
depth (the cross-section grows with depth squared) and uniform undistorted pixel positions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from uav_common.configuration import require
from uav_common.sensors import ANTI_UAV_EO_INTRINSICS, ANTI_UAV_IR_INTRINSICS, Intrinsics

# Points must be at least this far in front of the optical centre to count as projectable;
# closer points give unbounded pixel coordinates.
MIN_DEPTH_M = 1e-3

# A distorted projection is only trusted while the undistorted point lies within this factor of
# the image's normalised half-extent: far outside, a polynomial radial model folds back and
# would map points behind the image border into it.
_DISTORTION_TRUST_FACTOR = 1.5


# The paper's camera: an intermediate resolution between the Anti-UAV IR and EO sensors.
PAPER_INTRINSICS = Intrinsics(1176, 640, 1240.0, 1240.0, 579.0, 212.0)

INTRINSICS_PRESETS: dict[str, Intrinsics] = {
    'paper': PAPER_INTRINSICS,
    'anti_uav_ir': ANTI_UAV_IR_INTRINSICS,
    'anti_uav_eo': ANTI_UAV_EO_INTRINSICS,
}


def rotation_from_heading_inclination(heading_rad: np.ndarray | float,
                                      inclination_rad: np.ndarray | float) -> np.ndarray:
    """World-from-camera rotation(s) of a camera with no roll.

    Args:
        heading_rad: ``[...]`` rotation of the optical axis about world z (0 = along +x).
        inclination_rad: ``[...]`` pitch of the optical axis up from the horizontal.

    Returns:
        ``[..., 3, 3]`` rotations whose columns are the camera x (right), y (down) and
        z (forward) axes in world coordinates.
    """
    psi, theta = np.broadcast_arrays(np.asarray(heading_rad, dtype=np.float64),
                                     np.asarray(inclination_rad, dtype=np.float64))
    cp, sp = np.cos(psi), np.sin(psi)
    ct, st = np.cos(theta), np.sin(theta)
    # Columns: right = (sin psi, -cos psi, 0), forward = (ct cp, ct sp, st) and
    # down = forward x right (so right x down = forward: a right-handed optical frame).
    R = np.empty((*psi.shape, 3, 3))
    R[..., 0, 0] = sp
    R[..., 1, 0] = -cp
    R[..., 2, 0] = 0.0
    R[..., 0, 1] = st * cp
    R[..., 1, 1] = st * sp
    R[..., 2, 1] = -ct
    R[..., 0, 2] = ct * cp
    R[..., 1, 2] = ct * sp
    R[..., 2, 2] = st
    return R


def project_world(intrinsics: Intrinsics, points_world: np.ndarray, position_world: np.ndarray,
                  rotation_world_from_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                   np.ndarray]:
    """Project world points through one camera pose or a pose per point.

    The rotation is applied as explicit products and sums instead of a BLAS or einsum
    contraction, so each point's result depends only on that point's inputs: the generator
    projects candidates in batches of varying composition and must get the same pixels
    whatever the batch (its output is byte-identical across worker counts).

    Args:
        intrinsics: The camera's intrinsics.
        points_world: ``[N, 3]`` m, world frame.
        position_world: ``[3]`` or ``[N, 3]`` m, optical centre in the world frame.
        rotation_world_from_camera: ``[3, 3]`` or ``[N, 3, 3]``.

    Returns:
        ``uv_px [N, 2]`` (NaN where behind the camera), ``in_front [N]`` bool (depth above
        :data:`MIN_DEPTH_M`) and ``visible [N]`` bool (in front and inside the image).
    """
    rel = np.asarray(points_world, dtype=np.float64) - position_world  # [N, 3] world
    R = np.asarray(rotation_world_from_camera, dtype=np.float64)
    if R.ndim == 2:
        R = R[None]  # one pose for every point
    points_cam = np.empty_like(rel)  # [N, 3] optical: R^T (p - c) for every row
    for j in range(3):
        points_cam[:, j] = rel[:, 0] * R[:, 0, j] + rel[:, 1] * R[:, 1, j] + rel[:, 2] * R[:, 2, j]
    return _project_camera_points(intrinsics, points_cam)


def _project_camera_points(intrinsics: Intrinsics, points_cam: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixels of optical-frame points ``[T, 3]``: (uv_px [T, 2], in_front [T], visible [T])."""
    depth = points_cam[:, 2]
    in_front = depth > MIN_DEPTH_M
    safe = np.where(in_front, depth, 1.0)
    xy = points_cam[:, :2] / safe[:, None]  # [T, 2] normalised
    uv = intrinsics.pixel_from_normalized(xy)
    uv[~in_front] = np.nan
    visible = in_front & intrinsics.in_image(uv)
    if intrinsics.has_distortion:
        ideal = xy * np.array([intrinsics.fx_px, intrinsics.fy_px]) + np.array(
            [intrinsics.cx_px, intrinsics.cy_px])
        half = np.array([intrinsics.width_px, intrinsics.height_px]) / 2.0
        trusted = np.all(np.abs(ideal - half) <= _DISTORTION_TRUST_FACTOR * half, axis=1)
        visible &= trusted
    return uv, in_front, visible


@dataclass(frozen=True)
class Camera:
    """A camera with a fixed pose.

    Attributes:
        intrinsics: Pinhole intrinsics and distortion.
        position_world: ``[3]`` m, optical centre in the world frame.
        rotation_world_from_camera: ``[3, 3]``, columns = camera x/y/z axes in world.
    """

    intrinsics: Intrinsics
    position_world: np.ndarray = field(repr=False)
    rotation_world_from_camera: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        p = np.asarray(self.position_world, dtype=np.float64).reshape(3)
        R = np.asarray(self.rotation_world_from_camera, dtype=np.float64).reshape(3, 3)
        require(bool(np.all(np.isfinite(p))), 'position_world', p, 'finite')
        require(bool(np.allclose(R.T @ R, np.eye(3), atol=1e-6)) and np.linalg.det(R) > 0,
                'rotation_world_from_camera', R, 'a proper rotation matrix')
        object.__setattr__(self, 'position_world', p)
        object.__setattr__(self, 'rotation_world_from_camera', R)

    @staticmethod
    def from_height_inclination(intrinsics: Intrinsics, *, height_m: float,
                                inclination_rad: float, heading_rad: float = 0.0,
                                ground_xy_m: tuple[float, float] = (0.0, 0.0)) -> Camera:
        """A camera ``height_m`` above the ground point ``ground_xy_m``, pitched up."""
        position = np.array([ground_xy_m[0], ground_xy_m[1], height_m], dtype=np.float64)
        return Camera(intrinsics, position,
                      rotation_from_heading_inclination(heading_rad, inclination_rad))

    def project(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``points_world [T, 3]`` m -> ``(uv_px [T, 2], visible [T] bool)``.

        ``visible`` is false for points behind the camera (their uv is NaN) or outside the
        image.
        """
        uv, _, visible = project_world(self.intrinsics, points_world, self.position_world,
                                       self.rotation_world_from_camera)
        return uv, visible

    def to_camera(self, points_world: np.ndarray) -> np.ndarray:
        """``[T, 3]`` world -> ``[T, 3]`` optical frame, metres."""
        return (np.asarray(points_world) - self.position_world) @ self.rotation_world_from_camera

    def frustum_corners(self, near_m: float, far_m: float) -> np.ndarray:
        """``[2, 4, 3]`` world corners of the near and far planes (undistorted pinhole).

        Corner order per plane: top-left, top-right, bottom-right, bottom-left in the image.
        """
        return frustum_corners(self.intrinsics, self.position_world,
                               self.rotation_world_from_camera, near_m, far_m)


def frustum_corners(intrinsics: Intrinsics, position_world: np.ndarray,
                    rotation_world_from_camera: np.ndarray, near_m: float,
                    far_m: float) -> np.ndarray:
    """``[2, 4, 3]`` world corners of the frustum's near and far planes (see Camera)."""
    w, h = intrinsics.width_px, intrinsics.height_px
    uv = np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]])
    xy = intrinsics.normalized_from_pixel_undistorted(uv)  # [4, 2]
    rays = np.concatenate([xy, np.ones((4, 1))], axis=1)  # [4, 3] optical, z = 1
    depths = np.array([near_m, far_m], dtype=np.float64)
    points_cam = depths[:, None, None] * rays[None]  # [2, 4, 3]
    return points_cam @ np.asarray(rotation_world_from_camera).T + position_world


def sample_in_frustum(rng: np.random.Generator, intrinsics: Intrinsics, count: int,
                      near_m: float, far_m: float, *, margin_px: float = 0.0) -> np.ndarray:
    """Points uniform in the volume of the frustum between two depths, optical frame.

    Depth is drawn by inverse CDF of a density proportional to depth squared; the pixel
    position uniformly in the image shrunk by ``margin_px`` on every side. Together that is
    uniform in volume, because the cross-section at depth d is the image rectangle scaled by d.

    Returns:
        ``[count, 3]`` m, camera optical frame.
    """
    require(far_m > near_m > 0, 'far_m', far_m, f'greater than near_m={near_m} > 0')
    require(0 <= 2 * margin_px < min(intrinsics.width_px, intrinsics.height_px), 'margin_px',
            margin_px, 'non-negative and smaller than half the image')
    return frustum_points_from_draws(intrinsics, rng.random((count, 3)), near_m, far_m,
                                     margin_px=margin_px)


def frustum_points_from_draws(intrinsics: Intrinsics, draws: np.ndarray, near_m: float,
                              far_m: float, *, margin_px: float = 0.0) -> np.ndarray:
    """The points of :func:`sample_in_frustum` from its uniform draws ``[..., 3]`` in [0, 1).

    Element-wise, so the generator can draw per candidate and transform many at once.

    Returns:
        ``[..., 3]`` m, camera optical frame.
    """
    n3, f3 = near_m ** 3, far_m ** 3
    out = np.empty(draws.shape)
    depth = np.cbrt(n3 + draws[..., 0] * (f3 - n3))
    u = margin_px + draws[..., 1] * (intrinsics.width_px - 2 * margin_px)
    v = margin_px + draws[..., 2] * (intrinsics.height_px - 2 * margin_px)
    out[..., 0] = (u - intrinsics.cx_px) / intrinsics.fx_px * depth
    out[..., 1] = (v - intrinsics.cy_px) / intrinsics.fy_px * depth
    out[..., 2] = depth
    return out


def in_frustum(intrinsics: Intrinsics, points_cam: np.ndarray, near_m: float,
               far_m: float) -> np.ndarray:
    """``[T]`` bool: optical-frame points between the depth planes and inside the image rays."""
    depth = points_cam[:, 2]
    ok = (depth >= near_m) & (depth <= far_m)
    safe = np.where(depth > 0, depth, 1.0)
    uv = intrinsics.matrix[:2, :2] @ (points_cam[:, :2] / safe[:, None]).T
    uv = uv.T + np.array([intrinsics.cx_px, intrinsics.cy_px])
    return ok & (uv[:, 0] >= 0) & (uv[:, 0] <= intrinsics.width_px) & (uv[:, 1] >= 0) & (
        uv[:, 1] <= intrinsics.height_px)
