"""A synthetic dataset (written by :mod:`uav_synth.dataset`) as uav_predict reads it: whether a
folder is one, its records, and the ``[T, 2]`` pixel tracks with the image frame of each as
the training core takes them.

The one module of uav_predict that imports uav_synth (a test enforces it): the dataset format
is uav_synth's, and it is loaded only when a dataset is read.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from uav_predict.predictors.base import ImageFrames

if TYPE_CHECKING:
    from uav_synth.records import TrajectoryRecord


def is_synthetic_dataset(path: str | Path) -> bool:
    """Whether ``path`` is a synthetic dataset folder (it holds the dataset manifest)."""
    from uav_synth.dataset import MANIFEST_NAME

    path = Path(path)
    return path.is_dir() and (path / MANIFEST_NAME).is_file()


def load_synthetic_dataset(path: str | Path) -> Sequence[TrajectoryRecord]:
    """The trajectory records of the synthetic dataset at ``path``, in dataset order.

    Raises:
        DatasetFormatError: For a missing, truncated or corrupt dataset.
    """
    from uav_synth.dataset import load_dataset

    return load_dataset(path)


def tracks_from_dataset(path: str | Path) -> tuple[list[np.ndarray], ImageFrames]:
    """The ``[T, 2]`` pixel tracks of a synthetic dataset written by uav_synth, and their
    image frames (image width and principal point of each track's camera)."""
    records = list(load_synthetic_dataset(path))
    tracks = [np.asarray(record.track_uv, dtype=float) for record in records]
    frames = ImageFrames(
        np.array([[r.intrinsics.cx_px, r.intrinsics.cy_px] for r in records],
                 dtype=float).reshape(-1, 2),
        np.array([r.intrinsics.width_px for r in records], dtype=float))
    return tracks, frames
