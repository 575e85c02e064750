"""Readers for Anti-UAV tracking annotations: bounding boxes in, box centres out.

Two layouts are read (docs/EVALUATION.md, "Annotation formats"):

- **txt** (Anti-UAV410, thermal infrared, 640x512): one line per video frame, ``x,y,w,h`` in
  pixels with ``(x, y)`` the top-left corner; ``0,0,0,0`` means the target is absent or
  occluded. Commas or whitespace separate the values; trailing blank lines are ignored (a blank
  line *between* frames is an error, because it would shift every later frame by one).
- **json** (Anti-UAV 2020 RGB-T): ``{"exist": [0|1, ...], "gt_rect": [[x, y, w, h] | [], ...]}``.
  ``exist`` is trusted: a frame with ``exist=0`` is absent even if it carries a box. A frame
  with ``exist=1`` but no usable box (``[]`` or ``[0,0,0,0]``, which happens in the real
  files) has no position either and is also absent. ``RGB*`` files are 1920x1080, every other
  json file (``IR*``) 640x512.

The output is one :class:`AnnotatedSequence` per file: the box centre ``(x + w/2, y + h/2)``
per frame, NaN where the target is absent.

Every value is checked, so a corrupt file cannot silently become a wrong metric: each of
``x, y, w, h`` must be finite, ``w, h >= 0``, and ``|x|, |y|, w, h`` and the centre's
``|u|, |v|`` at most :data:`MAX_COORDINATE_PX` (1e5 px, fifty times the widest Anti-UAV
frame, so it never rejects a real box, not even one partly outside the image); anything else
is an :class:`~uav_predict.errors.AnnotationError` naming the file and the line (txt) or frame
(json). Errors quote at most 80 characters of the offending input.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uav_common.errors import excerpt
from uav_common.files import read_text_file
from uav_predict.errors import AnnotationError

LOG = logging.getLogger(__name__)

IR_IMAGE_SIZE_PX = (640, 512)
"""``(width, height)`` of Anti-UAV thermal-infrared frames."""
RGB_IMAGE_SIZE_PX = (1920, 1080)
"""``(width, height)`` of Anti-UAV visible-light (EO) frames."""

MAX_COORDINATE_PX = 1e5
"""Largest ``|x|``, ``|y|``, ``w`` and ``h`` of a box, px: far outside any image (Anti-UAV
frames are at most 1920 px wide), so only a corrupt value exceeds it. The box centres, and the
positions the online tracker accepts (:mod:`uav_predict.tracker`), are bounded by it too."""

ANNOTATION_SUFFIXES = ('.txt', '.json')
IGNORED_FOLDERS = frozenset({'att'})
"""Folders holding per-sequence attribute flags, not boxes (Anti-UAV410 ``<split>/att/``)."""

_SEPARATOR = re.compile(r'[,\s]+')


@dataclass(frozen=True)
class AnnotatedSequence:
    """The annotated target positions of one video.

    Attributes:
        name: Sequence name (file stem; ``<folder>/<stem>`` for json files, whose stems are
            ``IR_label`` / ``RGB_label`` in every sequence), with any bytes of the file name
            that are not UTF-8 as ``\\xNN`` escapes (:func:`printable_name`).
        centers_px: ``[F, 2]`` box centres ``(u, v)`` in image pixels, one row per frame,
            NaN in both columns where the target is absent.
        image_size_px: ``(width, height)`` of the frames, pixels.
        source: The file the sequence was read from.
    """

    name: str
    centers_px: np.ndarray
    image_size_px: tuple[int, int]
    source: Path

    def __post_init__(self) -> None:
        if self.centers_px.ndim != 2 or self.centers_px.shape[1] != 2:
            msg = f'{self.source}: centers_px must be [F, 2], got {self.centers_px.shape}'
            raise AnnotationError(msg)

    @property
    def frames(self) -> int:
        """Number of frames ``F``."""
        return int(self.centers_px.shape[0])

    @property
    def present(self) -> np.ndarray:
        """``[F]`` bool, True where the target has a position."""
        return np.all(np.isfinite(self.centers_px), axis=1)


def _box_center(box: tuple[float, ...], where: str) -> tuple[float, float]:
    """Centre of an ``x, y, w, h`` box, NaN for the all-zero "absent" box.

    Raises:
        AnnotationError: If a value is not finite, ``w`` or ``h`` is negative, or a value
            exceeds :data:`MAX_COORDINATE_PX` in magnitude.
    """
    if not all(math.isfinite(value) for value in box):
        msg = f'{where}: box {excerpt(list(box))} has a non-finite value'
        raise AnnotationError(msg)
    x, y, w, h = box
    if w < 0 or h < 0:
        msg = f'{where}: box {excerpt(list(box))} has a negative width or height'
        raise AnnotationError(msg)
    if max(abs(x), abs(y), w, h) > MAX_COORDINATE_PX:
        msg = (f'{where}: box {excerpt(list(box))} has a value beyond {MAX_COORDINATE_PX:g} px '
               '(not an image coordinate)')
        raise AnnotationError(msg)
    if x == 0 and y == 0 and w == 0 and h == 0:
        return math.nan, math.nan
    u, v = x + w / 2, y + h / 2
    if max(abs(u), abs(v)) > MAX_COORDINATE_PX:
        msg = (f'{where}: box {excerpt(list(box))} has its centre beyond '
               f'{MAX_COORDINATE_PX:g} px (not an image coordinate)')
        raise AnnotationError(msg)
    return u, v


def _read_txt(path: Path, text: str) -> np.ndarray:
    lines = text.splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    centers = np.full((len(lines), 2), np.nan)
    for number, line in enumerate(lines, start=1):
        where = f'{path}, line {number}'
        stripped = line.strip().strip('\ufeff')
        if not stripped:
            msg = f'{where}: blank line between frames (would shift every later frame)'
            raise AnnotationError(msg)
        fields = [f for f in _SEPARATOR.split(stripped) if f]
        if len(fields) != 4:
            msg = f'{where}: expected 4 values x,y,w,h, got {len(fields)}: {excerpt(stripped)}'
            raise AnnotationError(msg)
        try:
            box = tuple(float(f) for f in fields)
        except ValueError as exc:
            msg = f'{where}: not a number in {excerpt(stripped)}'
            raise AnnotationError(msg) from exc
        centers[number - 1] = _box_center(box, where)
    return centers


def _read_json(path: Path, text: str) -> np.ndarray:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        msg = f'{path}, line {exc.lineno}: not valid JSON ({exc.msg})'
        raise AnnotationError(msg) from exc
    except (ValueError, RecursionError) as exc:  # an integer of > 4300 digits; deep nesting
        msg = f'{path}: not valid JSON ({excerpt(str(exc))})'
        raise AnnotationError(msg) from exc
    if not isinstance(data, dict) or 'exist' not in data or 'gt_rect' not in data:
        msg = f'{path}: expected an object with "exist" and "gt_rect" lists'
        raise AnnotationError(msg)
    exist, rects = data['exist'], data['gt_rect']
    if not isinstance(exist, list) or not isinstance(rects, list):
        msg = f'{path}: "exist" and "gt_rect" must be lists'
        raise AnnotationError(msg)
    if len(exist) != len(rects):
        msg = f'{path}: "exist" has {len(exist)} frames but "gt_rect" has {len(rects)}'
        raise AnnotationError(msg)
    centers = np.full((len(rects), 2), np.nan)
    boxless = 0
    for frame, (flag, rect) in enumerate(zip(exist, rects, strict=True)):
        where = f'{path}, frame {frame}'
        if isinstance(flag, str) or flag not in (0, 1):
            msg = f'{where}: "exist" must be 0 or 1, got {excerpt(flag)}'
            raise AnnotationError(msg)
        if not isinstance(rect, list) or len(rect) not in (0, 4):
            msg = f'{where}: "gt_rect" entry must be [] or [x, y, w, h], got {excerpt(rect)}'
            raise AnnotationError(msg)
        if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in rect):
            msg = f'{where}: "gt_rect" entry {excerpt(rect)} has a non-number'
            raise AnnotationError(msg)
        if any(isinstance(v, int) and abs(v) > MAX_COORDINATE_PX for v in rect):
            # checked before float(), which overflows on integers beyond 1.8e308
            msg = (f'{where}: "gt_rect" entry {excerpt(rect)} has a value beyond '
                   f'{MAX_COORDINATE_PX:g} px (not an image coordinate)')
            raise AnnotationError(msg)
        center = _box_center(tuple(float(v) for v in rect), where) if rect else None
        if not flag:
            continue
        if center is None or math.isnan(center[0]):
            boxless += 1
            continue
        centers[frame] = center
    if boxless:
        LOG.info('%s: %d frame(s) with exist=1 but no box, treated as absent', path, boxless)
    return centers


def read_sequence(path: str | Path) -> AnnotatedSequence:
    """Read one annotation file (``.txt`` or ``.json``).

    Raises:
        AnnotationError: If the file cannot be read, has an unknown suffix, or is malformed;
            the message names the file and the line (txt) or frame (json).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in ANNOTATION_SUFFIXES:
        msg = f'{path}: not an annotation file (expected one of {", ".join(ANNOTATION_SUFFIXES)})'
        raise AnnotationError(msg)
    text = read_text_file(path, what='annotation file', error=AnnotationError)
    if suffix == '.txt':
        centers = _read_txt(path, text)
        name, size = path.stem, IR_IMAGE_SIZE_PX
    else:
        centers = _read_json(path, text)
        name = f'{path.parent.name}/{path.stem}' if path.parent.name else path.stem
        size = RGB_IMAGE_SIZE_PX if path.name.lower().startswith('rgb') else IR_IMAGE_SIZE_PX
    return AnnotatedSequence(name=printable_name(name), centers_px=centers, image_size_px=size,
                             source=path)


def printable_name(file_name: str) -> str:
    """``file_name`` (a path or part of one) as valid Unicode, for names and messages.

    Linux file names are bytes; Python keeps the bytes that are not UTF-8 as lone surrogates
    (:func:`os.fsdecode`), which no UTF-8 writer (CSV, Markdown, figures, ROS strings)
    accepts. Those bytes become ``\\xNN`` escapes here (``seq_\\xff``); a UTF-8 name is
    returned unchanged.
    """
    return os.fsencode(file_name).decode('utf-8', 'backslashreplace')


def annotation_files(path: str | Path) -> list[Path]:
    """The annotation files under ``path`` (itself if a file), sorted, ``att/`` folders skipped.

    Raises:
        AnnotationError: If ``path`` does not exist or holds no annotation file.
    """
    path = Path(path)
    if path.is_file():
        return [path]
    if not path.is_dir():
        msg = f'annotations not found: {path} is neither a file nor a folder'
        raise AnnotationError(msg)
    files = sorted(
        p for p in path.rglob('*')
        if p.is_file() and p.suffix.lower() in ANNOTATION_SUFFIXES
        and not p.name.startswith('.')
        and not IGNORED_FOLDERS.intersection(p.relative_to(path).parts[:-1]))
    if not files:
        msg = f'no annotation files (*.txt, *.json) under {path}'
        raise AnnotationError(msg)
    return files


def read_annotations(path_or_dir: str | Path) -> list[AnnotatedSequence]:
    """Read one annotation file, or every annotation file under a folder (recursively).

    Raises:
        AnnotationError: See :func:`read_sequence` and :func:`annotation_files`.
    """
    return [read_sequence(p) for p in annotation_files(path_or_dir)]
