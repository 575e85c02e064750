"""Label styles: their names and the kernels that apply them, vectorised over tracks.

The one implementation of what a style does to a label track, called by the synthetic
labels of :mod:`uav_synth.label_styles` (one track at a time) and by the training
augmentation of :mod:`uav_predict.data.augment` (all windows at once). The kernels take no
random stream: each caller draws the per-track parameters in its own seeded order and passes
them in. Arrays are ``[W, T, D]`` (``W`` tracks or windows, ``T`` frames, ``D`` = 2 image
coordinates, px); one track is the batch of one.

Where a style has two meanings, the meaning is a parameter: ``rounding``
(:data:`ROUNDINGS`) is ``corners`` (whole-pixel boxes, as tools store them) or
``centre_half_px`` (centres on the half-pixel grid), and ``max_run`` caps the run of a held
label (``None``: uncapped). docs/LABEL_STYLES.md describes every style and which meaning each
caller uses.
"""

from __future__ import annotations

import numpy as np

from uav_common.errors import ConfigError

STYLES = ('exact', 'rounded', 'held', 'fps_converted', 'keyframed', 'slow', 'detected')
"""Every label style, in a fixed order (the order of mixture weights)."""
ROUNDINGS = ('corners', 'centre_half_px')
"""How ``rounded`` labels are rounded (:func:`round_labels`)."""


def round_labels(center_px: np.ndarray, box_wh_px: np.ndarray | None, *, rounding: str
                 ) -> tuple[np.ndarray, np.ndarray | None]:
    """Rounded labels ``(center [..., 2], box [..., 2])``, px.

    ``corners``: whole-pixel boxes. The size is rounded to the nearest integer (at least 1 px)
    and the corner ``x = floor(u - w/2 + 1/2)`` to the nearest one, so a centre lies on whole
    pixels for an even size, on half pixels for an odd one, within 0.5 px of the truth.
    ``centre_half_px``: centres rounded to the nearest half pixel (within 0.25 px), sizes
    unchanged (``box_wh_px`` may be None).

    Raises:
        ConfigError: For an unknown ``rounding``, or ``corners`` without box sizes.
    """
    center = np.asarray(center_px, dtype=np.float64)
    if rounding == 'centre_half_px':
        return np.round(center * 2.0) / 2.0, box_wh_px
    if rounding != 'corners' or box_wh_px is None:
        msg = (f'rounding {rounding!r} needs box sizes' if rounding == 'corners'
               else f'unknown rounding {rounding!r} (expected one of {", ".join(ROUNDINGS)})')
        raise ConfigError(msg)
    size = np.maximum(np.floor(np.asarray(box_wh_px, dtype=np.float64) + 0.5), 1.0)
    corner = np.floor(center - size / 2.0 + 0.5)
    return corner + size / 2.0, size


def held_frames(hold: np.ndarray, *, max_run: int | None = None) -> np.ndarray:
    """``[W, T]`` int64: the frame whose label each frame shows when ``hold [W, T]`` bool
    frames repeat the label before them (frame 0 never does).

    A held frame shows the last frame that is not held, unless that run of identical labels
    already has ``max_run`` frames: then it starts a new run (``max_run`` 1 = never held,
    ``None`` = no cap).
    """
    hold = np.asarray(hold, dtype=bool)
    t = np.arange(hold.shape[-1])
    start = np.where(hold, 0, t)
    start[..., :1] = 0
    start = np.maximum.accumulate(start, axis=-1)
    if max_run is None:
        return start
    # a run of held frames after a free one restarts every max_run frames
    return start + (t - start) // max_run * max_run


def hold_labels(labels: np.ndarray, hold: np.ndarray, *, max_run: int | None = None
                ) -> np.ndarray:
    """``labels [W, T, D]`` with the held frames of ``hold [W, T]`` repeating earlier labels
    (:func:`held_frames`), bit for bit."""
    source = held_frames(hold, max_run=max_run)
    return np.take_along_axis(np.asarray(labels), source[..., None], axis=-2)


def step_lengths(track_px: np.ndarray) -> np.ndarray:
    """``[W, T-1]`` px, the length of each step of ``track_px [W, T, 2]`` (NaN where a frame of
    the pair is absent)."""
    return np.linalg.norm(np.diff(track_px, axis=-2), axis=-1)


def slow_factor(track_px: np.ndarray, median_step_px: np.ndarray) -> np.ndarray:
    """``[W]`` motion scale ``min(1, m / median step)`` that gives ``track_px [W, T, 2]`` the
    median step ``median_step_px [W]`` (``m``), px, or keeps a slower one: never above 1, and 1
    for a track that stands still or has one frame."""
    track = np.asarray(track_px, dtype=np.float64)
    if track.shape[-2] < 2:
        return np.ones(track.shape[:-2])
    median = np.median(step_lengths(track), axis=-1)
    moving = median > 0
    return np.where(moving, np.minimum(1.0, median_step_px / np.where(moving, median, 1.0)),
                    1.0)


def scale_motion(track_px: np.ndarray, factor: np.ndarray,
                 origin_px: np.ndarray | None = None) -> np.ndarray:
    """``track_px [W, T, 2]`` scaled by ``factor [W]`` about ``origin_px [W, 1, 2]`` (default:
    each track's first point, so the track starts where it did)."""
    track = np.asarray(track_px, dtype=np.float64)
    origin = track[:, :1] if origin_px is None else origin_px
    return origin + (track - origin) * np.asarray(factor)[:, None, None]
