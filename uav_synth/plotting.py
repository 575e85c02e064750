"""3D and image-space pictures of a dataset (PNG, matplotlib Agg).

- ``trajectories_3d.png``: for a few trajectories, the camera, its viewing frustum between the
  near and far depth (dotted grey, as in the paper's figure), the waypoints and the trajectory,
  in the world frame with equal axis scales.
- ``tracks_image.png``: many image tracks in pixel coordinates (u right, v down) with the image
  rectangle and the principal point.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import matplotlib

matplotlib.use('Agg')

import matplotlib.pyplot as plt
import numpy as np

from uav_common.files import atomic_path, new_folder
from uav_synth.camera import frustum_corners
from uav_synth.dataset import Dataset, TrajectoryRecord

if TYPE_CHECKING:
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.axes3d import Axes3D

FRUSTUM_STYLE: dict[str, Any] = {'color': '0.55', 'linestyle': ':', 'linewidth': 1.0}
NEAR_STYLE: dict[str, Any] = {'color': '0.3', 'linestyle': '--', 'linewidth': 1.0}


def _frustum_depths(dataset: Dataset) -> tuple[float, float]:
    camera = dataset.config.get('camera', {}) if isinstance(dataset.config, dict) else {}
    return float(camera.get('near_m', 10.0)), float(camera.get('far_m', 30.0))


def _set_axes_equal(ax: Axes3D, points: np.ndarray) -> None:
    """Equal scale on x, y, z around ``points [N, 3]`` (matplotlib 3D has no 'equal' aspect)."""
    low, high = points.min(axis=0), points.max(axis=0)
    centre = (low + high) / 2
    half = max(float(np.max(high - low)) / 2, 1e-3)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(max(centre[2] - half, min(0.0, low[2])), centre[2] + half)
    lim = np.array([ax.get_xlim(), ax.get_ylim(), ax.get_zlim()])
    ax.set_box_aspect(np.ptp(lim, axis=1))


def _draw_3d(ax: Axes3D, record: TrajectoryRecord, near_m: float, far_m: float) -> None:
    position = record.camera_position_world[0]
    corners = frustum_corners(record.intrinsics, position,
                              record.camera_rotation_world_from_camera[0], near_m, far_m)
    for plane, style in zip(corners, (NEAR_STYLE, FRUSTUM_STYLE), strict=True):
        loop = np.vstack([plane, plane[:1]])  # [5, 3] closed near / far rectangle
        ax.plot(loop[:, 0], loop[:, 1], loop[:, 2], **style)
    for k in range(4):
        ray = np.vstack([position, corners[1, k]])
        ax.plot(ray[:, 0], ray[:, 1], ray[:, 2], **FRUSTUM_STYLE)
    ax.scatter(*position, color='black', marker='^', s=40, label='camera')
    wp = record.waypoints_world
    ax.scatter(wp[:, 0], wp[:, 1], wp[:, 2], color='gold', edgecolor='black', s=30,
               depthshade=False, label='waypoints')
    p = record.points_world
    ax.plot(p[:, 0], p[:, 1], p[:, 2], color='purple', linewidth=1.8, label='trajectory')
    if record.planned_points_world is not None:
        q = record.planned_points_world
        ax.plot(q[:, 0], q[:, 1], q[:, 2], color='red', linewidth=1.0, label='planned')
    everything = np.vstack([corners.reshape(-1, 3), position[None], wp, p])
    _set_axes_equal(ax, everything)
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_zlabel('z [m]')
    ax.set_title(f'#{record.index}: {record.frames} frames @ {record.fps:.1f} fps, '
                 f'{record.speed_mps:.1f} m/s', fontsize=9)


def plot_3d(records: Sequence[TrajectoryRecord], near_m: float, far_m: float,
            out: Path) -> Path:
    """Write the 3D views of ``records`` (one panel each) to ``out``."""
    return _save(_figure_3d(records, near_m, far_m), out)


def _save(fig: Figure, out: Path) -> Path:
    """``fig`` written atomically to ``out`` as a PNG, and closed."""
    try:
        with atomic_path(out) as tmp:
            fig.savefig(tmp, dpi=110, format='png')
    finally:
        plt.close(fig)
    return out


def _figure_3d(records: Sequence[TrajectoryRecord], near_m: float, far_m: float) -> Figure:
    n = len(records)
    cols = min(n, 2)
    rows = (n + cols - 1) // cols
    fig = plt.figure(figsize=(6.5 * cols, 5.5 * rows))
    for i, record in enumerate(records):
        ax = cast('Axes3D', fig.add_subplot(rows, cols, i + 1, projection='3d'))
        _draw_3d(ax, record, near_m, far_m)
        # Look from behind and above the camera, towards the frustum.
        heading = np.degrees(np.arctan2(record.camera_rotation_world_from_camera[0, 1, 2],
                                        record.camera_rotation_world_from_camera[0, 0, 2]))
        ax.view_init(elev=20, azim=heading - 150)
        if i == 0:
            ax.legend(loc='upper left', fontsize=8)
    fig.tight_layout()
    return fig


def plot_image_tracks(records: Sequence[TrajectoryRecord], out: Path) -> Path:
    """Write many image tracks over the image rectangle of the first record to ``out``."""
    return _save(_figure_image(records), out)


def _figure_image(records: Sequence[TrajectoryRecord]) -> Figure:
    intr = records[0].intrinsics
    fig, ax = plt.subplots(figsize=(10, 10 * intr.height_px / intr.width_px + 0.8))
    cmap = plt.get_cmap('viridis')
    for i, record in enumerate(records):
        uv = record.track_uv
        colour = cmap(i / max(len(records) - 1, 1))
        ax.plot(uv[:, 0], uv[:, 1], color=colour, linewidth=0.7, alpha=0.8)
        ax.plot(uv[0, 0], uv[0, 1], 'o', color=colour, markersize=2.5)
    ax.add_patch(plt.Rectangle((0, 0), intr.width_px, intr.height_px, fill=False,
                               edgecolor='black', linewidth=1.5))
    ax.plot(intr.cx_px, intr.cy_px, '+', color='red', markersize=14, markeredgewidth=2,
            label=f'principal point ({intr.cx_px:g}, {intr.cy_px:g})')
    margin = 0.03 * intr.width_px
    ax.set_xlim(-margin, intr.width_px + margin)
    ax.set_ylim(intr.height_px + margin, -margin)  # v grows downwards in the image
    ax.set_aspect('equal')
    ax.set_xlabel('u [px]')
    ax.set_ylabel('v [px]')
    ax.set_title(f'{len(records)} tracks, {intr.width_px}x{intr.height_px} image '
                 '(dots mark the first frame)')
    ax.legend(loc='lower right')
    fig.tight_layout()
    return fig


def plot_dataset(dataset: Dataset, out_dir: str | Path, *, count_3d: int = 4,
                 count_image: int = 100) -> list[Path]:
    """Write ``trajectories_3d.png`` and ``tracks_image.png`` for ``dataset`` into ``out_dir``.

    Both appear together or neither: each is drawn into a temporary file, renamed into place
    once both are complete. On a failure (a full disk) ``out_dir`` keeps what it held before,
    and is removed again if this call created it.

    Raises:
        OutputError: If ``out_dir`` or a picture cannot be written.
    """
    out_dir = Path(out_dir)
    if len(dataset) == 0:
        return []
    near_m, far_m = _frustum_depths(dataset)
    records = list(dataset)
    paths = [out_dir / 'trajectories_3d.png', out_dir / 'tracks_image.png']
    figures = [_figure_3d(records[:count_3d], near_m, far_m),
               _figure_image(records[:count_image])]
    try:
        with new_folder(out_dir), atomic_path(paths[0]) as tmp_3d, \
                atomic_path(paths[1]) as tmp_image:
            for fig, tmp in zip(figures, (tmp_3d, tmp_image), strict=True):
                fig.savefig(tmp, dpi=110, format='png')
    finally:
        for fig in figures:
            plt.close(fig)
    return paths
