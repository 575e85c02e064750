"""Anti-UAV annotations to rosbag2 (mcap): the core of ``uav-predict convert-anti-uav``.

Pure core (no rclpy): messages are built and CDR-serialised with the rosbags Jazzy typestore, so
the bags play with a stock ``ros2 bag play`` and with the project's own evaluator node.

Per annotated frame one ``/uav/observation`` ``PointStamped`` (box centre px, frame ``i``
stamped ``t0 + i / fps``, NaN when absent: the track coasts); once per sequence
``/camera/camera_info`` (transient local; real width and height, nominal intrinsics of
:mod:`uav_common.sensors`) and ``/uav/sequence`` (its name); the sequence table in the bag
metadata (``custom_data['uav_traj.sequences']``). With ``multi_target`` the observations are
one ``/camera/detections`` ``PointCloud2`` per frame instead, ``id`` = the sequence's number
in the bag, an empty cloud where the PointStamped form has NaN. Sequences follow each other on
one timeline, each closed by an end-of-track frame (:mod:`uav_common.track_contract`) and a
``gap_s`` gap. With ``misses`` (:class:`uav_predict.data.misses.Misses`) detections are
hidden as ``uav-predict evaluate --misses`` hides them; the table row of a sequence then
lists them (``hidden``: ``[frame, u, v]``), so the evaluator scores against the truth.
Layout in full: bags/README.md and docs/ROS_INTERFACE.md ("Multi-target PointCloud2 layouts").
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from uav_common.bags import (
    BAG_OUTPUT,
    CAMERA_INFO_TOPIC,
    CAMERA_INFO_TYPE,
    DETECTIONS_TOPIC,
    DETECTIONS_TYPE,
    LATCHED_QOS,
    OBSERVATION_TOPIC,
    OBSERVATION_TYPE,
    SEQUENCE_TOPIC,
    SEQUENCE_TYPE,
    SEQUENCES_KEY,
    STREAM_QOS,
    cloud_cdr,
    connect,
    detection_cdr,
    mcap_bag,
    observation_cdr,
    point_cdr,
    string_cdr,
)
from uav_common.bags import camera_info_cdr as intrinsics_camera_info_cdr
from uav_common.cloud_layout import pack_detections
from uav_common.configuration import require
from uav_common.errors import BagError
from uav_common.files import atomic_entries
from uav_common.output_checks import check_output_folder, check_writable_folder
from uav_common.sensors import ANTI_UAV_EO_INTRINSICS, ANTI_UAV_IR_INTRINSICS, ANTI_UAV_SENSORS
from uav_common.track_contract import END_OF_TRACK_Z
from uav_predict.data.misses import Misses
from uav_predict.errors import AnnotationError

LOG = logging.getLogger(__name__)

SENSORS = ('ir', 'eo', 'auto')
#: Image size (w, h) px of each Anti-UAV sensor.
SENSOR_SIZES_PX = {name: (intr.width_px, intr.height_px)
                   for name, intr in ANTI_UAV_SENSORS.items()}



@dataclass(frozen=True)
class ConvertConfig:
    """How annotations become a bag.

    Attributes:
        fps: Frame rate of the recordings, Hz (Anti-UAV does not state one; 25 is reported).
        sensor: ``ir`` or ``eo`` keeps only sequences of that image size; ``auto`` takes each
            sequence's sensor from its image size.
        frame_id: ``header.frame_id`` of observations and camera info (camera optical frame).
        start_time_s: Stamp of the first frame of the first sequence, seconds since the epoch
            (fixed, so a conversion is reproducible byte for byte).
        gap_s: Time between the closing NaN of one sequence and the next sequence's first
            frame; longer than any sensible track-gap parameter of the predictor.
        multi_target: Write detection clouds on ``/camera/detections`` (one point per frame,
            ``id`` = the sequence's number) instead of PointStamped on ``/uav/observation``.
        misses: Detections to hide (None: none).
    """

    fps: float = 25.0
    sensor: str = 'auto'
    frame_id: str = 'camera_optical_frame'
    start_time_s: float = 1_600_000_000.0
    gap_s: float = 2.0
    multi_target: bool = False
    misses: Misses | None = None

    def __post_init__(self) -> None:
        require(math.isfinite(self.fps) and self.fps > 0, 'fps', self.fps, 'a positive number')
        require(self.sensor in SENSORS, 'sensor', self.sensor, f'one of {SENSORS}')
        require(bool(self.frame_id), 'frame_id', self.frame_id, 'a non-empty string')
        require(math.isfinite(self.start_time_s) and self.start_time_s >= 0, 'start_time_s',
                self.start_time_s, 'a non-negative number of seconds')
        require(math.isfinite(self.gap_s) and self.gap_s > 0, 'gap_s', self.gap_s,
                'a positive number of seconds')
        require(isinstance(self.multi_target, bool), 'multi_target', self.multi_target,
                'true or false')


@dataclass(frozen=True)
class SequenceEntry:
    """Where one sequence sits in a bag (the rows of ``custom_data['uav_traj.sequences']``)."""

    name: str
    source: str
    start_ns: int
    frames: int
    fps: float
    sensor: str
    width_px: int
    height_px: int
    target_id: int | None = None
    hidden: tuple[tuple[int, float, float], ...] = ()

    def as_dict(self) -> dict[str, Any]:
        """The table row (``target_id`` only in the multi-target form, ``hidden`` only with
        hidden detections)."""
        row = dict(self.__dict__)
        if row['target_id'] is None:
            del row['target_id']
        if row['hidden']:
            row['hidden'] = [list(h) for h in self.hidden]
        else:
            del row['hidden']
        return row


def sensor_of(image_size_px: tuple[int, int], *, source: Path | str) -> str:
    """``ir`` or ``eo`` from an image size (w, h).

    Raises:
        AnnotationError: For a size that is neither Anti-UAV sensor.
    """
    size = (int(image_size_px[0]), int(image_size_px[1]))
    for sensor, known in SENSOR_SIZES_PX.items():
        if size == known:
            return sensor
    msg = (f'{source}: image size {size[0]}x{size[1]} is neither the Anti-UAV IR (640x512) '
           'nor the EO (1920x1080) camera')
    raise AnnotationError(msg)


def camera_info_cdr(stamp_ns: int, sensor: str, frame_id: str) -> bytes:
    """A serialised CameraInfo of the sensor's nominal intrinsics (only the size is real)."""
    intr = ANTI_UAV_IR_INTRINSICS if sensor == 'ir' else ANTI_UAV_EO_INTRINSICS
    return intrinsics_camera_info_cdr(stamp_ns, intr, frame_id)


def _select(sequences: Sequence[Any], sensor: str, source: Path) -> list[tuple[Any, str]]:
    """The sequences to convert, each with its sensor."""
    chosen = []
    for seq in sequences:
        seq_sensor = sensor_of(seq.image_size_px, source=getattr(seq, 'source', source))
        if sensor in ('auto', seq_sensor):
            chosen.append((seq, seq_sensor))
    if not chosen:
        msg = f'{source}: no annotated sequence for sensor {sensor!r}'
        raise AnnotationError(msg)
    return chosen


def _entries(chosen: Sequence[tuple[Any, str]], config: ConvertConfig) -> list[SequenceEntry]:
    """Where each of the ``chosen`` ``(sequence, sensor)`` sits in the bag, one after another
    at ``config.fps``, separated by ``config.gap_s``."""
    period_ns = 1e9 / config.fps
    entries: list[SequenceEntry] = []
    start_ns = round(config.start_time_s * 1e9)
    for number, (seq, sensor) in enumerate(chosen):
        centers = np.asarray(seq.centers_px, dtype=float)
        frames = int(centers.shape[0])
        width, height = SENSOR_SIZES_PX[sensor]
        hidden: tuple[tuple[int, float, float], ...] = ()
        if config.misses is not None:
            mask = config.misses.hidden(str(seq.name), np.isfinite(centers).all(axis=1))
            hidden = tuple((int(i), float(centers[i, 0]), float(centers[i, 1]))
                           for i in np.flatnonzero(mask).tolist())
        entries.append(SequenceEntry(str(seq.name), str(getattr(seq, 'source', '')), start_ns,
                                     frames, float(config.fps), sensor, width, height,
                                     number if config.multi_target else None, hidden))
        # The closing end-of-track frame sits one period after the last frame, then the gap.
        start_ns += round(frames * period_ns) + round(config.gap_s * 1e9)
    return entries


def _frame_cdr(t_ns: int, entry: SequenceEntry, centers: np.ndarray, i: int,
               frame_id: str) -> bytes:
    """Frame ``i`` of a sequence as the track contract has it: the detection, a missed frame
    (NaN, or an empty cloud), or after the last frame the end of the track."""
    end = i >= entry.frames
    if entry.target_id is None:
        if end:
            return point_cdr(t_ns, (math.nan, math.nan, END_OF_TRACK_Z), frame_id)
        return observation_cdr(t_ns, centers[i], frame_id)
    if end:  # a NaN point of the id ends its track
        return detection_cdr(t_ns, entry.target_id, np.full(2, np.nan), frame_id)
    if not np.isfinite(centers[i]).all():  # not detected: the id is absent from the frame
        return cloud_cdr(t_ns, frame_id, pack_detections([], np.zeros((0, 2))))
    return detection_cdr(t_ns, entry.target_id, centers[i], frame_id)


def write_bag(out: Path | str, sequences: Sequence[Any], config: ConvertConfig, *,
              overwrite: bool = False, progress: bool = False,
              log_as: Path | None = None) -> list[SequenceEntry]:
    """Write ``sequences`` (AnnotatedSequence-like) one after another into one mcap bag.

    Args:
        out: The bag folder to create (atomically: a partial bag never appears under it).
        sequences: Objects with ``name``, ``centers_px [F, 2] px`` (NaN where absent),
            ``image_size_px (w, h)`` and ``source``.
        config: Frame rate, sensor choice, stamps.
        overwrite: Replace an existing bag at ``out``.
        progress: Show a tqdm bar over frames.
        log_as: The bag's name in the log line (default ``out``; for a bag written into a
            temporary folder, where it will be).

    Returns:
        Where each sequence sits in the bag.

    Raises:
        AnnotationError: Sequences of an unknown sensor, or none for the chosen one.
        BagError: If the bag cannot be written.
    """
    out = Path(out)
    chosen = _select(sequences, config.sensor, out)
    period_ns = 1e9 / config.fps
    entries = _entries(chosen, config)
    total = sum(e.frames + 1 for e in entries)
    with mcap_bag(out, overwrite=overwrite, error=BagError) as writer:
        writer.set_custom_data(SEQUENCES_KEY,
                               json.dumps([e.as_dict() for e in entries]))
        if config.multi_target:
            obs = connect(writer, DETECTIONS_TOPIC, DETECTIONS_TYPE, STREAM_QOS)
        else:
            obs = connect(writer, OBSERVATION_TOPIC, OBSERVATION_TYPE, STREAM_QOS)
        info = connect(writer, CAMERA_INFO_TOPIC, CAMERA_INFO_TYPE, LATCHED_QOS)
        name = connect(writer, SEQUENCE_TOPIC, SEQUENCE_TYPE, LATCHED_QOS)
        bar = tqdm(total=total, unit='frame', disable=not progress, desc=out.name)
        for (seq, _), entry in zip(chosen, entries, strict=True):
            writer.write(name, entry.start_ns, string_cdr(entry.name))
            writer.write(info, entry.start_ns,
                         camera_info_cdr(entry.start_ns, entry.sensor, config.frame_id))
            centers = np.array(seq.centers_px, dtype=float)  # [F, 2] px
            centers[[i for i, _, _ in entry.hidden]] = np.nan
            for i in range(entry.frames + 1):
                t_ns = entry.start_ns + round(i * period_ns)
                writer.write(obs, t_ns, _frame_cdr(t_ns, entry, centers, i, config.frame_id))
            bar.update(entry.frames + 1)
        bar.close()
    LOG.info('wrote %s: %d sequence(s), %d observations', log_as or out, len(entries), total)
    return entries


def convert(source: Path | str | Sequence[Path | str], out: Path | str, config: ConvertConfig,
            *, per_sequence: bool = False, overwrite: bool = False,
            progress: bool = False) -> list[Path]:
    """Convert annotation files or folders to one bag, or to one bag per sequence.

    Args:
        source: An Anti-UAV ``.txt`` / ``.json`` annotation file or a folder of them, or
            several; their sequences go into the bag in the order given.
        out: The bag folder; with ``per_sequence`` the folder that receives one bag per
            sequence, named after it, all of them at once
            (:func:`uav_common.files.atomic_entries`): a new folder appears whole, an
            existing one keeps its other entries.
        config: See :class:`ConvertConfig`.
        per_sequence: One bag per sequence instead of one for all.
        overwrite: Replace existing bags.
        progress: Show progress bars.

    Returns:
        The bags written.
    """
    from uav_predict.data.annotations import read_annotations

    sources = [Path(source)] if isinstance(source, str | Path) else [Path(s) for s in source]
    out = Path(out)
    # Each sequence's source is recorded relative to the folder it was found in (a file's
    # own folder), never as a machine's absolute path.
    if per_sequence:  # fail before reading the annotations
        check_writable_folder(out)
    else:
        check_output_folder(out, BAG_OUTPUT, overwrite=overwrite)
    sequences = [dataclasses.replace(seq, source=_relative_source(seq.source, path))
                 for path in sources for seq in read_annotations(path)]
    source = sources[0] if len(sources) == 1 else Path(', '.join(map(str, sources)))
    if not sequences:
        msg = f'{source}: no annotation files found'
        raise AnnotationError(msg)
    chosen = _select(sequences, config.sensor, source)
    if not per_sequence:
        write_bag(out, [seq for seq, _ in chosen], config, overwrite=overwrite,
                  progress=progress)
        return [out]
    names = bag_names([str(seq.name) for seq, _ in chosen])
    # All bags are written into one hidden folder and appear together (refused before any
    # is written): an interrupted run leaves no set of complete-looking bags behind.
    with atomic_entries(out, names, BAG_OUTPUT, overwrite=overwrite) as tmp:
        for (seq, _), name in tqdm(list(zip(chosen, names, strict=True)), unit='bag',
                                   disable=not progress or len(chosen) < 2):
            write_bag(tmp / name, [seq], config, log_as=out / name)
    return [out / name for name in names]


def _relative_source(source: Path, given: Path) -> Path:
    base = given if given.is_dir() else given.parent
    try:
        return Path(source).resolve().relative_to(base.resolve())
    except ValueError:
        return Path(Path(source).name)


def bag_names(names: Sequence[str]) -> list[str]:
    """Distinct, safe folder names for one bag per sequence, in order.

    Characters other than letters, digits, ``_``, ``-`` and ``.`` become ``_`` (so
    ``seq/IR_label`` is ``seq_IR_label``), leading dots are dropped (no ``.``, ``..`` or hidden
    folders), and a repeated name gets ``_2``, ``_3``, ... appended.
    """
    used: set[str] = set()
    result = []
    for name in names:
        base = re.sub(r'[^A-Za-z0-9_.-]', '_', name).lstrip('.') or 'sequence'
        candidate, k = base, 2
        while candidate.lower() in used:  # also distinct on case-insensitive file systems
            candidate, k = f'{base}_{k}', k + 1
        used.add(candidate.lower())
        result.append(candidate)
    return result
