"""How closely PD-controlled flights follow their planned MSTs (``uav-synth flight-report``).

Draws candidates exactly as the generator does (candidate ``i`` from ``SeedSequence([seed,
i])``: scene, time allocation, minimum-snap plan), keeps those whose plan is feasible for the
vehicle and stays in the image, flies them all in one batch, and writes:

- ``flight.png``: the paper's first figure: camera frustum, waypoints, planned MST and executed
  flight in 3D, with a zoomed-in detail around the largest deviation;
- ``tracking_error.csv`` / ``tracking_error.md``: mean and max tracking error in metres and in
  pixels (flown vs planned, projected at the camera frame rate), binned by average speed.
"""

from __future__ import annotations

import csv
import io
import itertools
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from uav_common.errors import UavTrajError
from uav_common.files import atomic_directory
from uav_common.limits import available_memory_bytes, format_bytes
from uav_common.output_checks import OutputKind, check_output_folder
from uav_synth.errors import UavSynthError
from uav_synth.flight.feasibility import check_flight_feasibility
from uav_synth.flight.quadrotor import QuadrotorParams
from uav_synth.flight.simulate import Flight, SimulationConfig, fly_flat_outputs, sample_trajectory

LOGGER = logging.getLogger(__name__)
SPEED_BINS_MPS = (0.0, 1.0, 2.0, 3.0, 4.0, 6.0, np.inf)
# Peak memory per flight and per Hz of the simulation rate: every flight's states at every
# step are held until the report is drawn. Measured: 3.8 GB above the interpreter's own for
# 60 flights of the default generator at 500 Hz.
FLIGHT_BYTES_PER_HZ = 130_000
COLUMNS = ('speed_bin_mps', 'flights', 'frames', 'mean_error_m', 'max_error_m', 'mean_error_px',
           'max_error_px')


@dataclass(frozen=True)
class FlownCandidate:
    """One flown candidate with what the figure and the table need."""

    index: int
    scene: Any
    trajectory: Any
    flight: Flight
    frame_times_s: np.ndarray  # [T] s
    error_m: np.ndarray  # [T] flown vs planned at the frames
    error_px: np.ndarray  # [T]
    average_speed_mps: float


def _candidates(count: int, seed: int, params: QuadrotorParams, config: SimulationConfig,
                max_candidates: int) -> tuple[list[tuple[int, Any, Any, Any]], dict[str, int]]:
    """Feasible, visible plans (index, scene, trajectory, reference) and rejection counts."""
    from uav_synth.camera import project_world
    from uav_synth.pipeline.config import SynthConfig
    from uav_synth.pipeline.sampling import sample_scene
    from uav_synth.pipeline.stages import plan_scene as _plan

    kept: list[tuple[int, Any, Any, Any]] = []
    rejected = {'solver_failed': 0, 'infeasible_flight': 0, 'not_visible': 0}
    synth = SynthConfig()
    with tqdm(total=count, desc='planning', unit='traj', leave=False) as bar:
        for index in range(max_candidates):
            if len(kept) == count:
                break
            rng = np.random.default_rng(np.random.SeedSequence([seed, index]))
            scene = sample_scene(rng, synth)
            try:
                trajectory, _ = _plan(scene)
            except (UavTrajError, np.linalg.LinAlgError):
                rejected['solver_failed'] += 1
                continue
            reference = sample_trajectory(trajectory, config)
            if not check_flight_feasibility(reference, params).feasible:
                rejected['infeasible_flight'] += 1
                continue
            frames = np.arange(int(trajectory.duration_s * scene.fps) + 1) / scene.fps
            _, _, visible = project_world(scene.intrinsics, trajectory.position.evaluate(frames),
                                          scene.camera_position_world,
                                          scene.base_rotation_world_from_camera)
            if len(frames) < 2 or not visible.all():
                rejected['not_visible'] += 1
                continue
            kept.append((index, scene, trajectory, reference))
            bar.update(1)
    if len(kept) < count:
        msg = (f'only {len(kept)} of {count} flyable candidates in {max_candidates} '
               f'(seed {seed}); rejected: {rejected}')
        raise UavSynthError(msg)
    return kept, rejected


def fly_candidates(count: int, seed: int, *, params: QuadrotorParams | None = None,
                   config: SimulationConfig | None = None,
                   max_candidates: int = 100_000) -> tuple[list[FlownCandidate], dict[str, int]]:
    """Plan, check and fly ``count`` candidates of the default generator configuration."""
    from uav_synth.camera import project_world

    params = params or QuadrotorParams()
    config = config or SimulationConfig()
    kept, rejected = _candidates(count, seed, params, config, max_candidates)
    flights = fly_flat_outputs([k[3] for k in kept], params=params, config=config,
                               show_progress=True)
    flown = []
    for (index, scene, trajectory, _), flight in zip(kept, flights, strict=True):
        frames = np.arange(int(trajectory.duration_s * scene.fps) + 1) / scene.fps  # [T] s
        executed = flight.position_at(frames)  # [T, 3] m world
        planned = trajectory.position.evaluate(frames)
        rotation = scene.base_rotation_world_from_camera
        uv_flown, _, _ = project_world(scene.intrinsics, executed, scene.camera_position_world,
                                       rotation)
        uv_plan, _, _ = project_world(scene.intrinsics, planned, scene.camera_position_world,
                                      rotation)
        speed = float(np.linalg.norm(flight.velocity_world, axis=1).mean())
        flown.append(FlownCandidate(index, scene, trajectory, flight, frames,
                                    np.linalg.norm(executed - planned, axis=1),
                                    np.linalg.norm(uv_flown - uv_plan, axis=1), speed))
    return flown, rejected


def error_table(flown: list[FlownCandidate]) -> list[dict[str, Any]]:
    """Rows of COLUMNS: tracking error per average-speed bin (frames pooled within a bin)."""
    rows = []
    speeds = np.array([f.average_speed_mps for f in flown])
    for low, high in itertools.pairwise(SPEED_BINS_MPS):
        members = [f for f, s in zip(flown, speeds, strict=True) if low <= s < high]
        label = f'{low:g}+' if np.isinf(high) else f'{low:g}-{high:g}'
        if not members:
            rows.append({'speed_bin_mps': label, 'flights': 0, 'frames': 0,
                         **dict.fromkeys(COLUMNS[3:], float('nan'))})
            continue
        metres = np.concatenate([f.error_m for f in members])
        pixels = np.concatenate([f.error_px for f in members])
        rows.append({'speed_bin_mps': label, 'flights': len(members), 'frames': len(metres),
                     'mean_error_m': float(metres.mean()), 'max_error_m': float(metres.max()),
                     'mean_error_px': float(pixels.mean()), 'max_error_px': float(pixels.max())})
    return rows


def _csv(rows: list[dict[str, Any]]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=COLUMNS, lineterminator='\n')
    writer.writeheader()
    for row in rows:
        writer.writerow({k: (f'{v:.6g}' if isinstance(v, float) else v) for k, v in row.items()})
    return buffer.getvalue()


def _markdown(rows: list[dict[str, Any]], rejected: dict[str, int], seed: int) -> str:
    header = ('| average speed (m/s) | flights | frames | mean error (m) | max error (m) '
              '| mean error (px) | max error (px) |')
    lines = ['# Tracking error of PD-controlled flights vs their planned MSTs', '',
             f'Seed {seed}; rejected before flying: '
             + ', '.join(f'{k}={v}' for k, v in rejected.items()) + '.', '', header,
             '|' + '---|' * 7]
    for row in rows:
        if row['flights'] == 0:
            lines.append(f'| {row["speed_bin_mps"]} | 0 | 0 | - | - | - | - |')
            continue
        lines.append(f'| {row["speed_bin_mps"]} | {row["flights"]} | {row["frames"]} '
                     f'| {row["mean_error_m"]:.4f} | {row["max_error_m"]:.4f} '
                     f'| {row["mean_error_px"]:.3f} | {row["max_error_px"]:.3f} |')
    return '\n'.join(lines) + '\n'


def _draw_frustum(axes: Any, corners: np.ndarray, camera: np.ndarray) -> None:
    """The camera and its frustum ``corners [2, 4, 3]`` m (near, far) on 3D ``axes``, which
    are scaled to hold all of it in equal units."""
    for plane in corners:
        closed = np.vstack([plane, plane[:1]])
        axes.plot(*closed.T, color='gray', linestyle=':', linewidth=1.0)
    for corner in corners[1]:
        axes.plot(*np.stack([camera, corner]).T, color='gray', linestyle=':', linewidth=1.0)
    axes.scatter(*camera, color='black', marker='^', s=40, label='camera')
    everything = np.vstack([corners.reshape(-1, 3), camera[None]])
    centre = (everything.max(axis=0) + everything.min(axis=0)) / 2
    half = (everything.max(axis=0) - everything.min(axis=0)).max() / 2
    axes.set_xlim(centre[0] - half, centre[0] + half)
    axes.set_ylim(centre[1] - half, centre[1] + half)
    axes.set_zlim(centre[2] - half, centre[2] + half)


def _draw(candidate: FlownCandidate, path: Path) -> None:
    """The paper's Figure 1 for one candidate, plus a zoomed detail of its worst deviation."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from uav_synth.camera import frustum_corners

    scene, flight = candidate.scene, candidate.flight
    corners = frustum_corners(scene.intrinsics, scene.camera_position_world,
                              scene.base_rotation_world_from_camera, scene.near_m, scene.far_m)
    t = np.linspace(0.0, candidate.trajectory.duration_s, 2000)
    planned = candidate.trajectory.position.evaluate(t)  # [2000, 3] m
    executed = flight.position_at(t)
    worst = int(np.argmax(np.linalg.norm(executed - planned, axis=1)))
    box = max(0.15, 4 * float(np.linalg.norm(executed[worst] - planned[worst])))

    def inside(points: np.ndarray) -> np.ndarray:
        """``points`` with samples outside the detail box set to NaN (3D axes do not clip)."""
        out = points.copy()
        out[np.any(np.abs(points - planned[worst]) > box, axis=1)] = np.nan
        return out

    figure = plt.figure(figsize=(13, 6))
    overview = figure.add_subplot(1, 2, 1, projection='3d')
    detail = figure.add_subplot(1, 2, 2, projection='3d')
    for axes, plan_xyz, flown_xyz in ((overview, planned, executed),
                                      (detail, inside(planned), inside(executed))):
        axes.plot(*plan_xyz.T, color='purple', linewidth=2.0, label='planned MST')
        axes.plot(*flown_xyz.T, color='red', linewidth=1.0, label='PD-controlled flight')
        axes.set_xlabel('x (m)')
        axes.set_ylabel('y (m)')
        axes.set_zlabel('z (m)')
    overview.scatter(*scene.waypoints_world.T, color='gold', edgecolor='black', s=50,
                     label='waypoints', depthshade=False)
    _draw_frustum(overview, corners, scene.camera_position_world)
    overview.set_title(f'candidate {candidate.index}: {candidate.average_speed_mps:.1f} m/s '
                       f'average, max error {candidate.error_m.max() * 100:.1f} cm')
    overview.legend(loc='upper left', fontsize=8)
    detail.scatter(*planned[worst], color='black', marker='x', s=40,
                   label=f'largest deviation, t={t[worst]:.2f} s')
    detail.set_xlim(planned[worst, 0] - box, planned[worst, 0] + box)
    detail.set_ylim(planned[worst, 1] - box, planned[worst, 1] + box)
    detail.set_zlim(planned[worst, 2] - box, planned[worst, 2] + box)
    detail.set_title(f'detail: {2 * box:.2f} m cube around the largest deviation '
                     f'({np.linalg.norm(executed[worst] - planned[worst]) * 100:.1f} cm)')
    detail.legend(loc='upper left', fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


#: The folder ``flight-report`` writes (what its ``--overwrite`` may replace).
REPORT_OUTPUT = OutputKind('flight report', 'tracking_error.csv',
                           ('tracking_error.csv', 'tracking_error.md', 'flight.png'))


def write_report(out: str | Path, *, count: int, seed: int,
                 config: SimulationConfig | None = None, overwrite: bool = False) -> str:
    """Fly ``count`` candidates and write the report folder ``out``; return its markdown table.

    Raises:
        UavSynthError: On ``count < 1`` or a ``count`` whose flights would need more memory
            than is available (before anything is flown), or too few feasible candidates.
        OutputError: If ``out`` may not be written (checked before anything is flown).
    """
    if count < 1:
        msg = f'--count={count} is invalid: must be >= 1'
        raise UavSynthError(msg)
    rate_hz = (config or SimulationConfig()).rate_hz
    each = rate_hz * FLIGHT_BYTES_PER_HZ
    available = available_memory_bytes()
    if available is not None and count * each > available:
        msg = (f'--count={count} does not fit: flying it needs about '
               f'{format_bytes(count * each)} of memory ({format_bytes(each)} per flight at '
               f'{rate_hz:g} Hz), more than the {format_bytes(available)} available')
        raise UavSynthError(msg)
    check_output_folder(out, REPORT_OUTPUT, overwrite=overwrite)
    flown, rejected = fly_candidates(count, seed, config=config)
    rows = error_table(flown)
    markdown = _markdown(rows, rejected, seed)
    with atomic_directory(out, REPORT_OUTPUT, overwrite=overwrite) as folder:
        (folder / 'tracking_error.csv').write_text(_csv(rows), encoding='utf-8')
        (folder / 'tracking_error.md').write_text(markdown, encoding='utf-8')
        worst = max(flown, key=lambda f: f.average_speed_mps)
        _draw(worst, folder / 'flight.png')
    return markdown
