"""Labelled sequences: their labels drawn in a style and written as Anti-UAV annotations.

Shared by the flight-log projection (:mod:`uav_synth.flight_logs`) and the labelling of a
synthetic dataset (:mod:`uav_synth.dataset_labels`). Each run of consecutive visible frames
is labelled in one style (:mod:`uav_synth.label_styles`); a label outside the image is made
absent. Boxes are square, ``drone_size_m`` at the target's depth, at least ``min_box_px``.

Output (:func:`write_annotations`): ``<sequence>/IR_label.json`` (``ir``, 640x512) or
``RGB_label.json`` (``eo``, 1920x1080) in the Anti-UAV JSON layout, which ``uav-predict
evaluate --annotations`` reads, and ``projection.yaml`` recording the run and every
sequence. Details: docs/LABEL_STYLES.md.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from uav_common.files import atomic_directory
from uav_common.output_checks import OutputKind
from uav_common.sensors import ANTI_UAV_EO_INTRINSICS, ANTI_UAV_IR_INTRINSICS, Intrinsics
from uav_synth.label_style_config import LabelStyleConfig
from uav_synth.label_styles import MIXTURE, draw_style, label_track

SENSORS: dict[str, tuple[Intrinsics, str]] = {
    'ir': (ANTI_UAV_IR_INTRINSICS, 'IR_label.json'),
    'eo': (ANTI_UAV_EO_INTRINSICS, 'RGB_label.json'),
}
"""Sensor preset -> (intrinsics, annotation file name the Anti-UAV reader sizes by)."""
FORMAT_NAME = 'uav-synth-labels'
FORMAT_VERSION = 1
RECORD_NAME = 'projection.yaml'


def _is_record(path: Path) -> bool:
    try:
        data = yaml.safe_load(path.read_text(encoding='utf-8'))
    except (yaml.YAMLError, RecursionError):
        return False
    return isinstance(data, dict) and data.get('format') == FORMAT_NAME


LABELS_OUTPUT = OutputKind('label folder', RECORD_NAME,
                           (RECORD_NAME, '*_cam[0-9]*', 'track_[0-9]*'), _is_record)


@dataclass(frozen=True, eq=False)
class LabelledSequence:
    """The labels of one sequence, ready to be written.

    Attributes:
        name: Folder name of the sequence (``<flight>_cam<k>``, ``track_<index>``).
        center_uv: ``[F, 2]`` px, labelled box centres, image frame, NaN where absent.
        box_wh_px: ``[F, 2]`` px, box sizes (NaN where absent).
        style: The label style used.
        details: What to record about the sequence in ``projection.yaml``.
    """

    name: str
    center_uv: np.ndarray
    box_wh_px: np.ndarray
    style: str
    details: dict[str, Any] = field(default_factory=dict)


def box_size_px(depth_m: np.ndarray, intrinsics: Intrinsics, *, drone_size_m: float,
                min_box_px: float) -> np.ndarray:
    """``[F, 2]`` px box width and height of a ``drone_size_m`` target at ``depth_m [F]``."""
    depth = np.asarray(depth_m, dtype=np.float64)
    return np.maximum(min_box_px, np.stack([intrinsics.fx_px * drone_size_m / depth,
                                            intrinsics.fy_px * drone_size_m / depth], axis=1))


def label_visible_runs(track_uv: np.ndarray, visible: np.ndarray, box_wh_px: np.ndarray,
                       intrinsics: Intrinsics, rng: np.random.Generator, *, fps: float,
                       style: str, styles: LabelStyleConfig
                       ) -> tuple[np.ndarray, np.ndarray, str, list[dict[str, Any]]]:
    """Label each run of consecutive ``visible [F]`` frames of ``track_uv [F, 2]`` px.

    For ``mixture`` one style is drawn for the whole sequence. A label outside the image is
    made absent.

    Returns:
        ``(center_uv [F, 2], box_wh_px [F, 2], style, runs)``, NaN where absent; ``runs``
        lists each labelled run's first frame, end frame (exclusive) and drawn parameters.
    """
    name = draw_style(rng, styles.weights) if style == MIXTURE else style
    centers = np.full(track_uv.shape, np.nan)
    boxes = np.full(track_uv.shape, np.nan)
    runs: list[dict[str, Any]] = []
    edges = np.diff(np.concatenate([[0], visible.astype(np.int8), [0]]))
    for start, end in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True):
        labels = label_track(track_uv[start:end], rng, fps=fps, style=name, config=styles,
                             box_wh_px=box_wh_px[start:end])
        centers[start:end] = labels.center_uv
        boxes[start:end] = labels.box_wh_px
        runs.append({'start': int(start), 'end': int(end), **labels.parameters})
    outside = ~intrinsics.in_image(np.nan_to_num(centers, nan=-1.0))
    centers[outside] = np.nan
    boxes[outside] = np.nan
    return centers, boxes, name, runs


def _number(value: float) -> int | float:
    """A JSON number: whole values as integers (the rounded style writes whole pixels)."""
    return int(value) if float(value).is_integer() else float(value)


def annotation_json(center_uv: np.ndarray, box_wh_px: np.ndarray) -> str:
    """The Anti-UAV JSON text of one sequence: ``x, y`` is the top-left corner."""
    exist, rects = [], []
    for (u, v), (w, h) in zip(center_uv.tolist(), box_wh_px.tolist(), strict=True):
        if math.isfinite(u) and math.isfinite(v):
            exist.append(1)
            rects.append([_number(u - w / 2), _number(v - h / 2), _number(w), _number(h)])
        else:
            exist.append(0)
            rects.append([])
    return json.dumps({'exist': exist, 'gt_rect': rects}) + '\n'


def write_annotations(out: str | Path, sequences: Sequence[LabelledSequence], *, sensor: str,
                      record: dict[str, Any], overwrite: bool = False) -> Path:
    """Write ``sequences`` and ``projection.yaml`` (``record`` plus the sequences) atomically.

    Raises:
        OutputError: See :func:`uav_common.files.atomic_directory`.
    """
    file_name = SENSORS[sensor][1]
    document = {'format': FORMAT_NAME, 'version': FORMAT_VERSION, **record,
                'sequences': [{'name': s.name, 'style': s.style, **s.details}
                              for s in sequences]}
    with atomic_directory(out, LABELS_OUTPUT, overwrite=overwrite) as tmp:
        for sequence in sequences:
            folder = tmp / sequence.name
            folder.mkdir()
            (folder / file_name).write_text(
                annotation_json(sequence.center_uv, sequence.box_wh_px), encoding='utf-8')
        text = yaml.safe_dump(document, sort_keys=False, default_flow_style=None)
        (tmp / RECORD_NAME).write_text(text, encoding='utf-8')
    return Path(out)
