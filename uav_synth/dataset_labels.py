"""A synthetic dataset written as annotation files in a label style.

:func:`label_dataset` labels every record of a dataset (sequences ``track_<index>``) for
the sensor preset closest in image size to its camera, keeping pixel coordinates; a track
that leaves that image is skipped. The result is written with
:func:`uav_synth.labelled_sequences.write_annotations`. Details: docs/LABEL_STYLES.md.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from uav_common.configuration import require
from uav_common.sensors import Intrinsics
from uav_synth.dataset import Dataset
from uav_synth.flight_logs import FlightLogError
from uav_synth.label_style_config import LabelStyleConfig
from uav_synth.label_styles import check_style_name
from uav_synth.labelled_sequences import (
    SENSORS,
    LabelledSequence,
    box_size_px,
    label_visible_runs,
)

LOG = logging.getLogger(__name__)


def closest_sensor(intrinsics: Intrinsics) -> str:
    """The preset whose image size is closest to ``intrinsics``' (log-ratio of each side)."""
    def gap(name: str) -> float:
        preset = SENSORS[name][0]
        return (abs(math.log(intrinsics.width_px / preset.width_px))
                + abs(math.log(intrinsics.height_px / preset.height_px)))

    return min(SENSORS, key=gap)


def label_dataset(dataset: Dataset, *, style: str, seed: int, sensor: str | None = None,
                  styles: LabelStyleConfig | None = None, drone_size_m: float = 0.5,
                  min_box_px: float = 2.0) -> tuple[list[LabelledSequence], dict[str, Any]]:
    """Label every record of a synthetic dataset in ``style``.

    The sequences are written for ``sensor`` (default: the preset closest in image size to
    the first record's camera; pixel coordinates are kept, never rescaled). A record whose
    track leaves that preset's image is skipped (counted in the record). Record ``i`` is
    labelled with ``default_rng([seed, index])``. Boxes: ``drone_size_m`` at the record's
    depth, with its own camera's focal lengths.

    Raises:
        FlightLogError: If no record fits the chosen image.
    """
    check_style_name(style)
    require(isinstance(seed, int) and seed >= 0, 'seed', seed, 'an integer >= 0')
    for name, value in (('drone_size_m', drone_size_m), ('min_box_px', min_box_px)):
        require(math.isfinite(value) and value > 0, name, value, 'a positive number')
    styles = styles or LabelStyleConfig()
    if sensor is None:
        sensor = closest_sensor(dataset.records[0].intrinsics) if len(dataset) else 'ir'
    image = SENSORS[sensor][0]
    sequences, skipped = [], []
    for record in dataset:
        track = np.asarray(record.track_uv, dtype=np.float64)
        if not np.all(image.in_image(track)):
            skipped.append(record.index)
            continue
        rel = record.points_world - record.camera_position_world  # [T, 3] world
        depth = np.einsum('tij,ti->tj', record.camera_rotation_world_from_camera, rel)[:, 2]
        boxes = box_size_px(depth, record.intrinsics, drone_size_m=drone_size_m,
                            min_box_px=min_box_px)
        visible = np.ones(len(track), dtype=bool)
        centers, boxes, name, runs = label_visible_runs(
            track, visible, boxes, image, np.random.default_rng([seed, record.index]),
            fps=record.fps, style=style, styles=styles)
        sequences.append(LabelledSequence(
            name=f'track_{record.index:06d}', center_uv=centers, box_wh_px=boxes, style=name,
            details={'index': record.index, 'fps': record.fps, 'frames': len(track),
                     'present': int(np.all(np.isfinite(centers), axis=1).sum()),
                     'runs': runs}))
    if not sequences:
        msg = (f'no track of the dataset fits the {sensor} image ({image.width_px}x'
               f'{image.height_px} px); {len(skipped)} skipped')
        raise FlightLogError(msg)
    if skipped:
        LOG.warning('%d of %d tracks leave the %dx%d image and are skipped', len(skipped),
                    len(dataset), image.width_px, image.height_px)
    source = dataset.path.name if dataset.path is not None else None
    record_out = {'source': 'synthetic dataset', 'dataset': source, 'seed': seed,
                  'style': style, 'sensor': sensor, 'drone_size_m': drone_size_m,
                  'min_box_px': min_box_px, 'skipped_indices': skipped}
    return sequences, record_out
