"""Camera intrinsics, and the nominal intrinsics of the real sensors the project is scored on.

:class:`Intrinsics` is the pinhole with Brown-Conrady distortion that both packages use: the
synthesis projects with it (:mod:`uav_synth.camera` adds the pose, frustum and projection of
world points), and the bag converter and the nodes turn it into ``sensor_msgs/CameraInfo``.
Image coordinates ``(u, v)`` are pixels, u right, v down, origin at the top-left pixel corner
(docs/CONVENTIONS.md).

The Anti-UAV IR and EO cameras (:data:`ANTI_UAV_SENSORS`) publish no calibration: only their
image sizes are real, the focal lengths are plausible guesses (see the comment at the presets).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from uav_common.configuration import require


def _is_real(value: Any) -> bool:
    """A finite real number that is not a boolean (configs never read true as 1)."""
    if not isinstance(value, int | float | np.integer | np.floating) or isinstance(
            value, bool | np.bool_):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:  # an int beyond the float range
        return False


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics plus Brown-Conrady (OpenCV / ROS ``plumb_bob``) distortion.

    Attributes:
        width_px: Image width, pixels.
        height_px: Image height, pixels.
        fx_px: Focal length along u, pixels.
        fy_px: Focal length along v, pixels.
        cx_px: Principal point u, pixels.
        cy_px: Principal point v, pixels.
        distortion: ``(k1, k2, p1, p2, k3)``; all zero means an ideal pinhole.

    The principal point must lie inside the image (``0 <= cx_px <= width_px``, ``0 <= cy_px
    <= height_px``). An intrinsics block in a config file must give every field but
    ``distortion`` (``CONFIG_REQUIRED_KEYS``): the defaults are the paper camera's, and a
    partial block would silently mix them with the given values.
    """

    CONFIG_REQUIRED_KEYS: ClassVar[tuple[str, ...]] = ('width_px', 'height_px', 'fx_px',
                                                       'fy_px', 'cx_px', 'cy_px')

    width_px: int = 1176
    height_px: int = 640
    fx_px: float = 1240.0
    fy_px: float = 1240.0
    cx_px: float = 579.0
    cy_px: float = 212.0
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ('width_px', 'height_px'):
            value = getattr(self, name)
            require(_is_real(value) and float(value).is_integer() and value > 0, name, value,
                    'a positive integer')
            object.__setattr__(self, name, int(value))
        for name in ('fx_px', 'fy_px'):
            value = getattr(self, name)
            require(_is_real(value) and value > 0, name, value, 'a positive finite number')
        for name, size in (('cx_px', self.width_px), ('cy_px', self.height_px)):
            value = getattr(self, name)
            require(_is_real(value), name, value, 'finite')
            require(0 <= value <= size, name, value,
                    f'inside the image, between 0 and {size} px (the principal point)')
        require(isinstance(self.distortion, tuple | list | np.ndarray)
                and len(self.distortion) == 5 and all(_is_real(d) for d in self.distortion),
                'distortion', self.distortion, 'five finite numbers (k1, k2, p1, p2, k3)')
        dist = tuple(float(d) for d in self.distortion)
        object.__setattr__(self, 'distortion', dist)
        for name in ('fx_px', 'fy_px', 'cx_px', 'cy_px'):
            object.__setattr__(self, name, float(getattr(self, name)))

    @property
    def matrix(self) -> np.ndarray:
        """``[3, 3]`` camera matrix K."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px],
                         [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        return any(d != 0.0 for d in self.distortion)

    @property
    def horizontal_fov_deg(self) -> float:
        """Full horizontal field of view of the undistorted pinhole, degrees."""
        left = np.arctan2(self.cx_px, self.fx_px)
        right = np.arctan2(self.width_px - self.cx_px, self.fx_px)
        return float(np.degrees(left + right))

    def as_array(self) -> np.ndarray:
        """``[11]`` float64: width, height, fx, fy, cx, cy, k1, k2, p1, p2, k3."""
        return np.array([self.width_px, self.height_px, self.fx_px, self.fy_px, self.cx_px,
                         self.cy_px, *self.distortion], dtype=np.float64)

    @staticmethod
    def from_array(values: np.ndarray) -> Intrinsics:
        """Inverse of :meth:`as_array`."""
        v = [float(x) for x in values]
        return Intrinsics(int(v[0]), int(v[1]), v[2], v[3], v[4], v[5], tuple(v[6:11]))  # type: ignore[arg-type]

    def pixel_from_normalized(self, xy: np.ndarray) -> np.ndarray:
        """Apply distortion and K to ``[..., 2]`` normalised coordinates ``(x/z, y/z)``.

        Returns:
            ``[..., 2]`` pixel coordinates ``(u, v)``.
        """
        x = xy[..., 0]
        y = xy[..., 1]
        if self.has_distortion:
            k1, k2, p1, p2, k3 = self.distortion
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
            yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
            x, y = xd, yd
        return np.stack([self.fx_px * x + self.cx_px, self.fy_px * y + self.cy_px], axis=-1)

    def normalized_from_pixel_undistorted(self, uv_px: np.ndarray) -> np.ndarray:
        """``[..., 2]`` ideal-pinhole pixels -> normalised ``(x/z, y/z)`` (no distortion)."""
        return np.stack([(uv_px[..., 0] - self.cx_px) / self.fx_px,
                         (uv_px[..., 1] - self.cy_px) / self.fy_px], axis=-1)

    def in_image(self, uv_px: np.ndarray) -> np.ndarray:
        """``[...]`` bool: inside ``[0, width) x [0, height)``."""
        u = uv_px[..., 0]
        v = uv_px[..., 1]
        return (u >= 0.0) & (u < self.width_px) & (v >= 0.0) & (v < self.height_px)


# Anti-UAV publishes no calibration. These focal lengths are plausible guesses, not measured:
# IR 640x512 with f = 800 px gives a 43.6 deg horizontal field of view (a typical 25 mm lens on
# a 17 um uncooled microbolometer is in that range); EO 1920x1080 with f = 2100 px gives
# 49.1 deg, close to the paper camera's 50.7 deg. Principal points at the image centre.
ANTI_UAV_IR_INTRINSICS = Intrinsics(640, 512, 800.0, 800.0, 320.0, 256.0)
ANTI_UAV_EO_INTRINSICS = Intrinsics(1920, 1080, 2100.0, 2100.0, 960.0, 540.0)

#: The Anti-UAV sensors by the name the converter and the flight logs use.
ANTI_UAV_SENSORS: dict[str, Intrinsics] = {'ir': ANTI_UAV_IR_INTRINSICS,
                                           'eo': ANTI_UAV_EO_INTRINSICS}
