"""The tracks of a synthetic dataset (written by :mod:`uav_synth.dataset`) as the training
core takes them: ``[T, 2]`` pixel tracks and the image frame of each.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from uav_predict.predictors.base import ImageFrames


def tracks_from_dataset(path: str | Path) -> tuple[list[np.ndarray], ImageFrames]:
    """The ``[T, 2]`` pixel tracks of a synthetic dataset written by uav_synth, and their
    image frames (image width and principal point of each track's camera)."""
    from uav_synth.dataset import load_dataset

    dataset = load_dataset(path)
    records = list(getattr(dataset, 'records', dataset))
    tracks = [np.asarray(record.track_uv, dtype=float) for record in records]
    frames = ImageFrames(
        np.array([[r.intrinsics.cx_px, r.intrinsics.cy_px] for r in records],
                 dtype=float).reshape(-1, 2),
        np.array([r.intrinsics.width_px for r in records], dtype=float))
    return tracks, frames
