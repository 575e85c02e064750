"""Real flight logs seen by virtual static cameras, written as Anti-UAV annotations.

For validation only (never for training): real flight dynamics, projected through this
project's camera model, with a known label style (:mod:`uav_synth.label_styles`).

Input: one pose per line, ``timestamp tx ty tz qx qy qz qw`` (s, m in a world frame with z
up, quaternion read and checked but not used), timestamps strictly increasing, ``#`` lines
skipped. The log is resampled to ``fps`` by linear interpolation. :func:`place_cameras` draws
``cameras`` static cameras per flight from a seed, each looking at the centre of the flight's
bounding box from a distance at which every position projects in front of the camera and
inside the image less ``margin_fraction`` (closed form), or drawn from ``distance_m``. A
frame that still falls outside is written absent (``exist`` 0), never cut. Boxes are square,
``drone_size_m`` at the target's depth, at least ``min_box_px``.

The sequences (``<flight>_cam<k>``) are written by
:func:`uav_synth.labelled_sequences.write_annotations`; the record of the run names seed,
style, sensor, frame rate, every camera and the source file names (never paths). Details:
docs/LABEL_STYLES.md.
"""

from __future__ import annotations

import logging
import math
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uav_common.configuration import require
from uav_common.errors import excerpt
from uav_common.files import read_text_file
from uav_common.limits import check_room
from uav_common.sensors import Intrinsics
from uav_synth.camera import Camera, rotation_from_heading_inclination
from uav_synth.errors import UavSynthError
from uav_synth.label_style_config import LabelStyleConfig
from uav_synth.label_styles import check_style_name
from uav_synth.labelled_sequences import (
    SENSORS,
    LabelledSequence,
    box_size_px,
    label_visible_runs,
)

LOG = logging.getLogger(__name__)

LOG_SUFFIXES = ('.txt', '.csv', '.log')
"""File suffixes taken from a folder of flight logs (a file given by name may have any)."""
_FIELDS = 8


class FlightLogError(UavSynthError, ValueError):
    """A flight log that cannot be read (the message names the file and line)."""


@dataclass(frozen=True, eq=False)
class FlightLog:
    """One flight: poses in time.

    Attributes:
        name: The log file's stem.
        stamps_s: ``[N]`` s, strictly increasing.
        positions_world: ``[N, 3]`` m, world frame (z up).
    """

    name: str
    stamps_s: np.ndarray
    positions_world: np.ndarray

    def resampled(self, fps: float) -> tuple[np.ndarray, np.ndarray]:
        """``(stamps_s [T], positions_world [T, 3] m)`` at ``t0 + k / fps`` within the log.

        Positions are linearly interpolated in time.
        """
        t0 = float(self.stamps_s[0])
        frames = math.floor((float(self.stamps_s[-1]) - t0) * fps + 1e-9) + 1
        stamps = t0 + np.arange(frames) / fps
        positions = np.stack([np.interp(stamps, self.stamps_s, self.positions_world[:, j])
                              for j in range(3)], axis=1)
        return stamps, positions


def read_flight_log(path: str | Path) -> FlightLog:
    """Read one flight log (see the module docstring for the format).

    Raises:
        FlightLogError: Naming the file and line: unreadable, not UTF-8, a line without 8
            numbers, a non-finite value, a timestamp that does not increase, fewer than 2 poses.
    """
    path = Path(path)
    text = read_text_file(path, what='flight log', error=FlightLogError)
    rows: list[tuple[float, ...]] = []
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip().lstrip('\ufeff')
        if not stripped or stripped.startswith('#'):
            continue
        where = f'{path}, line {number}'
        fields = stripped.replace(',', ' ').split()
        if len(fields) != _FIELDS:
            msg = (f'{where}: expected 8 values "timestamp tx ty tz qx qy qz qw", got '
                   f'{len(fields)}: {excerpt(stripped)}')
            raise FlightLogError(msg)
        try:
            values = tuple(float(f) for f in fields)
        except ValueError as exc:
            msg = f'{where}: not a number in {excerpt(stripped)}'
            raise FlightLogError(msg) from exc
        if not all(math.isfinite(v) for v in values):
            msg = f'{where}: non-finite value in {excerpt(stripped)}'
            raise FlightLogError(msg)
        if rows and values[0] <= rows[-1][0]:
            msg = (f'{where}: timestamp {values[0]!r} does not increase (previous '
                   f'{rows[-1][0]!r})')
            raise FlightLogError(msg)
        rows.append(values)
    if len(rows) < 2:
        msg = f'{path}: {len(rows)} pose(s); a flight log needs at least 2'
        raise FlightLogError(msg)
    data = np.array(rows)  # [N, 8]
    return FlightLog(name=path.stem, stamps_s=data[:, 0], positions_world=data[:, 1:4])


def flight_log_files(paths: Iterable[str | Path]) -> list[Path]:
    """The flight log files named by ``paths`` (files, or folders: their ``*.txt``, ``*.csv``,
    ``*.log`` files, not recursive), in the order given, each folder's sorted.

    Raises:
        FlightLogError: A path that does not exist, a folder without logs, or two logs with
            the same stem (their sequences would collide).
    """
    files: list[Path] = []
    for given in paths:
        path = Path(given)
        if path.is_dir():
            found = sorted(p for p in path.iterdir() if p.is_file()
                           and p.suffix.lower() in LOG_SUFFIXES and not p.name.startswith('.'))
            if not found:
                msg = f'no flight logs ({", ".join(LOG_SUFFIXES)}) in folder {path}'
                raise FlightLogError(msg)
            files.extend(found)
        elif path.is_file():
            files.append(path)
        else:
            msg = f'flight log not found: {path}'
            raise FlightLogError(msg)
    stems: dict[str, Path] = {}
    for path in files:
        if path.stem in stems:
            msg = f'two flight logs named {path.stem!r}: {stems[path.stem]} and {path}'
            raise FlightLogError(msg)
        stems[path.stem] = path
    return files


def _is_range(value: object, *, positive: bool = True) -> bool:
    return (isinstance(value, tuple) and len(value) == 2
            and all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                    for v in value)
            and value[0] <= value[1] and (not positive or value[0] > 0))


@dataclass(frozen=True)
class ProjectionConfig:
    """How flights are seen and labelled.

    Attributes:
        cameras: Cameras per flight.
        sensor: ``ir`` (640x512) or ``eo`` (1920x1080) preset of :mod:`uav_synth.camera`.
        fps: Camera frame rate, frames per second.
        style: Label style name, or ``mixture``.
        distance_m: ``(low, high)`` camera distance to the flight's centre, m, uniform, raised
            to the fitting distance where shorter; None: the fitting distance.
        margin_fraction: Image margin kept free on every side, a fraction of the image size.
        inclination_deg: ``(low, high)`` pitch of the camera up from the horizontal, uniform.
        min_depth_m: Least depth of any flight position in front of the camera, m.
        drone_size_m: Nominal size of the drone, m (the box side at its depth).
        min_box_px: Least box side, px.
        styles: Label style parameters and mixture weights.
    """

    cameras: int = 4
    sensor: str = 'ir'
    fps: float = 30.0
    style: str = 'exact'
    distance_m: tuple[float, float] | None = None
    margin_fraction: float = 0.1
    inclination_deg: tuple[float, float] = (0.0, 20.0)
    min_depth_m: float = 1.0
    drone_size_m: float = 0.5
    min_box_px: float = 2.0
    styles: LabelStyleConfig = field(default_factory=LabelStyleConfig)

    def __post_init__(self) -> None:
        require(isinstance(self.cameras, int) and not isinstance(self.cameras, bool)
                and self.cameras >= 1, 'cameras', self.cameras, 'an integer >= 1')
        require(self.sensor in SENSORS, 'sensor', self.sensor, f'one of {", ".join(SENSORS)}')
        require(isinstance(self.fps, int | float) and math.isfinite(self.fps) and self.fps > 0,
                'fps', self.fps, 'a positive frame rate')
        check_style_name(self.style)
        require(self.distance_m is None or _is_range(self.distance_m), 'distance_m',
                self.distance_m, 'none or 0 < low <= high (m)')
        require(0.0 <= self.margin_fraction < 0.5, 'margin_fraction', self.margin_fraction,
                'in [0, 0.5)')
        require(_is_range(self.inclination_deg, positive=False)
                and self.inclination_deg[0] >= -80 and self.inclination_deg[1] <= 80,
                'inclination_deg', self.inclination_deg, '-80 <= low <= high <= 80 (deg)')
        for name in ('min_depth_m', 'drone_size_m', 'min_box_px'):
            value = getattr(self, name)
            require(isinstance(value, int | float) and math.isfinite(value) and value > 0,
                    name, value, 'a positive number')

    @property
    def intrinsics(self) -> Intrinsics:
        return SENSORS[self.sensor][0]


@dataclass(frozen=True, eq=False)
class CameraPlacement:
    """One virtual camera of a flight.

    Attributes:
        camera: Pose and intrinsics.
        heading_rad: Direction of the optical axis about world z (0 = +x).
        inclination_rad: Pitch of the optical axis up from the horizontal.
        distance_m: Distance from the optical centre to the flight's centre, m.
        fit_distance_m: The least distance at which the flight fits the image, m.
    """

    camera: Camera
    heading_rad: float
    inclination_rad: float
    distance_m: float
    fit_distance_m: float


def fit_distance_m(points_world: np.ndarray, center_world: np.ndarray,
                   rotation_world_from_camera: np.ndarray, intrinsics: Intrinsics, *,
                   margin_fraction: float, min_depth_m: float) -> float:
    """Least ``d`` for which a camera at ``center - d * forward`` sees every point in the image.

    "In the image": at least ``min_depth_m`` deep and inside the image shrunk by
    ``margin_fraction`` of its width (height) on the left and right (top and bottom), for an
    undistorted pinhole. With the camera on the axis through ``center``, a point's optical
    coordinates are ``(x, y, z + d)`` for its coordinates ``(x, y, z)`` relative to the centre,
    so each bound on ``u`` or ``v`` is linear in ``d``.

    Args:
        points_world: ``[N, 3]`` m, world frame.
        center_world: ``[3]`` m, the point the camera looks at.
        rotation_world_from_camera: ``[3, 3]``.
        intrinsics: The camera's intrinsics.
    """
    rel = (np.asarray(points_world) - center_world) @ rotation_world_from_camera  # [N, 3] opt.
    x, y, z = rel[:, 0], rel[:, 1], rel[:, 2]
    k = intrinsics
    mu, mv = margin_fraction * k.width_px, margin_fraction * k.height_px
    bounds = [np.full(len(rel), min_depth_m) - z]
    for coord, focal, low, high in ((x, k.fx_px, mu - k.cx_px, k.width_px - mu - k.cx_px),
                                    (y, k.fy_px, mv - k.cy_px, k.height_px - mv - k.cy_px)):
        # focal * coord / (z + d) must lie in [low, high] (low < 0 < high)
        bounds.append(np.where(coord > 0, focal * coord / high, focal * coord / low) - z)
    return float(max(np.max(b) for b in bounds))


def place_cameras(points_world: np.ndarray, config: ProjectionConfig,
                  rng: Sequence[np.random.Generator]) -> list[CameraPlacement]:
    """One camera per generator in ``rng`` around the flight ``points_world [N, 3]`` m.

    See the module docstring for the geometry.
    """
    points = np.asarray(points_world, dtype=np.float64)
    center = (points.min(axis=0) + points.max(axis=0)) / 2.0  # [3] world, bounding-box centre
    placements = []
    for generator in rng:
        heading = float(generator.uniform(0.0, 2.0 * math.pi))
        inclination = math.radians(float(generator.uniform(*config.inclination_deg)))
        rotation = rotation_from_heading_inclination(heading, inclination)
        fit = fit_distance_m(points, center, rotation, config.intrinsics,
                             margin_fraction=config.margin_fraction,
                             min_depth_m=config.min_depth_m)
        distance = fit
        if config.distance_m is not None:
            distance = max(fit, float(generator.uniform(*config.distance_m)))
        position = center - distance * rotation[:, 2]
        placements.append(CameraPlacement(Camera(config.intrinsics, position, rotation),
                                          heading, inclination, distance, fit))
    return placements


def _flight_key(name: str) -> int:
    """A seed component from a flight's name, so its cameras do not depend on the others."""
    return zlib.crc32(name.encode('utf-8'))


def _camera_record(placement: CameraPlacement) -> dict[str, Any]:
    camera = placement.camera
    k = camera.intrinsics
    return {
        'position_world_m': [float(v) for v in camera.position_world],
        'rotation_world_from_camera': [[float(v) for v in row]
                                       for row in camera.rotation_world_from_camera],
        'heading_deg': math.degrees(placement.heading_rad),
        'inclination_deg': math.degrees(placement.inclination_rad),
        'distance_m': placement.distance_m,
        'fit_distance_m': placement.fit_distance_m,
        'intrinsics': {'width_px': k.width_px, 'height_px': k.height_px, 'fx_px': k.fx_px,
                       'fy_px': k.fy_px, 'cx_px': k.cx_px, 'cy_px': k.cy_px,
                       'distortion': list(k.distortion)},
    }


def project_flight(log: FlightLog, config: ProjectionConfig, seed: int
                   ) -> list[LabelledSequence]:
    """The labelled sequences of ``config.cameras`` virtual cameras watching ``log``.

    Camera ``k`` of a flight is drawn from ``default_rng([seed, crc32(name), k, 0])`` and its
    labels from ``[..., 1]``: reproducible from the seed, independent of the other flights.
    """
    _, points = log.resampled(config.fps)  # [T, 3] world
    key = _flight_key(log.name)
    placements = place_cameras(points, config, [np.random.default_rng([seed, key, k, 0])
                                                for k in range(config.cameras)])
    sequences = []
    for k, placement in enumerate(placements):
        camera = placement.camera
        track, visible = camera.project(points)
        depth = camera.to_camera(points)[:, 2]
        boxes = box_size_px(np.where(visible, depth, 1.0), camera.intrinsics,
                            drone_size_m=config.drone_size_m, min_box_px=config.min_box_px)
        centers, boxes, style, runs = label_visible_runs(
            track, visible, boxes, camera.intrinsics, np.random.default_rng([seed, key, k, 1]),
            fps=config.fps, style=config.style, styles=config.styles)
        present = int(np.all(np.isfinite(centers), axis=1).sum())
        if present < len(points):
            LOG.info('%s camera %d: %d of %d frames absent (outside the image)', log.name, k,
                     len(points) - present, len(points))
        sequences.append(LabelledSequence(
            name=f'{log.name}_cam{k}', center_uv=centers, box_wh_px=boxes, style=style,
            details={'source': log.name, 'camera': _camera_record(placement),
                     'frames': len(points), 'present': present, 'runs': runs}))
    return sequences


# Bytes of one labelled frame on disk (its JSON flag and box) and, below that, in memory.
# Measured: 199 MB of annotations for the 2.4 million frames of 40 cameras at 60 fps watching
# a 1,000 s log (83 bytes each), at a peak of 90 MB above the interpreter's own.
LABEL_FRAME_BYTES = 100


def labelled_frames(logs: Sequence[FlightLog], config: ProjectionConfig) -> int:
    """Frames :func:`project_flights` labels for ``logs``: each of ``config.cameras``
    cameras sees every frame of each log resampled at ``config.fps``."""
    total = 0
    for log in logs:
        span_s = float(log.stamps_s[-1]) - float(log.stamps_s[0])
        total += (math.floor(span_s * config.fps + 1e-9) + 1) * config.cameras
    return total


def project_flights(files: Sequence[Path], config: ProjectionConfig, seed: int, *,
                    out: str | Path | None = None
                    ) -> tuple[list[LabelledSequence], dict[str, Any]]:
    """Read and project every flight log; the sequences and the record of the run.

    Args:
        files: The flight logs.
        config: Cameras, frame rate, styles.
        seed: The run's seed.
        out: If given, the folder the annotations will be written to: the labels of every
            camera at every frame (:func:`labelled_frames`) must fit the free disk there and
            the available memory, checked before any is projected.

    Raises:
        FlightLogError: For an unreadable log, or labels that do not fit (``out``).
    """
    require(isinstance(seed, int) and seed >= 0, 'seed', seed, 'an integer >= 0')
    logs = [read_flight_log(path) for path in files]
    if out is not None:
        frames = labelled_frames(logs, config)
        check_room(frames * LABEL_FRAME_BYTES, frames * LABEL_FRAME_BYTES, out,
                   f'{frames} labelled frames ({len(logs)} flights x {config.cameras} cameras '
                   f'at {config.fps:g} fps)', FlightLogError)
    sequences: list[LabelledSequence] = []
    for log in logs:
        sequences.extend(project_flight(log, config, seed))
    record = {'source': 'flight logs', 'seed': seed, 'style': config.style,
              'sensor': config.sensor, 'fps': config.fps, 'cameras': config.cameras,
              'distance_m': None if config.distance_m is None else list(config.distance_m),
              'margin_fraction': config.margin_fraction,
              'inclination_deg': list(config.inclination_deg),
              'drone_size_m': config.drone_size_m, 'min_box_px': config.min_box_px,
              'source_files': [path.name for path in files]}
    return sequences, record


