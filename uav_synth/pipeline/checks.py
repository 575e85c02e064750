"""The sanity checks of a candidate, one small named function each.

A check returns a :class:`Failure` (the rejection reason of :data:`REJECTION_REASONS` and a
detail) or None. :func:`judge_tracks` applies them to every projected track of a group in the
order the generator has always used: finite values, visibility (``outside``: reject, or keep
the longest visible run), length, altitude, pixel step. The statistics they need are computed
for all tracks at once (:class:`TrackStats`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uav_synth.pipeline.config import ChecksConfig


@dataclass(frozen=True)
class Failure:
    """Why a candidate was rejected: a reason of REJECTION_REASONS and a human detail."""

    reason: str
    detail: str


@dataclass(frozen=True)
class Kept:
    """The kept frames ``[first, stop)`` of a track and the seconds its first frame moved."""

    first: int
    stop: int
    skipped_s: float


def frame_count(frames: int, checks: ChecksConfig) -> Failure | None:
    """Before planning any frame: too few frames, or too many when nothing can be cut."""
    if frames < checks.min_frames:
        return Failure('too_short', f'{frames} frames')
    if frames > checks.max_frames and checks.outside == 'reject':
        return Failure('too_long', f'{frames} frames')
    return None


def planned_view(hidden: int, behind: int) -> Failure | None:
    """Before a simulated flight: the plan itself leaves the view (the controller follows the
    plan closely, and a flight costs far more than a plan)."""
    if not hidden:
        return None
    return Failure('behind_camera' if behind else 'left_image',
                   'the planned trajectory leaves the view')


def finite(bad_frames: int) -> Failure | None:
    """Every position (and flown yaw) is finite."""
    if bad_frames:
        return Failure('non_finite', 'trajectory evaluated to NaN or inf')
    return None


def length(frames: int, checks: ChecksConfig) -> Failure | None:
    """The kept track is not longer than ``max_frames``."""
    if frames > checks.max_frames:
        return Failure('too_long', f'{frames} frames')
    return None


def altitude(z_min_m: float, checks: ChecksConfig) -> Failure | None:
    """The kept track stays above ``min_altitude_m`` (if set)."""
    if checks.min_altitude_m is not None and z_min_m < checks.min_altitude_m:
        return Failure('below_ground', f'z down to {z_min_m:.2f} m')
    return None


def pixel_step(largest_px: float, checks: ChecksConfig) -> Failure | None:
    """No image displacement between consecutive frames above ``max_step_px``."""
    if largest_px > checks.max_step_px:
        return Failure('pixel_step', f'{largest_px:.1f} px in one frame')
    return None


def longest_run(mask: np.ndarray) -> tuple[int, int]:
    """``[start, stop)`` of the longest run of True in ``mask`` (``(0, 0)`` if none)."""
    if not mask.any():
        return 0, 0
    padded = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    starts, stops = edges[::2], edges[1::2]
    best = int(np.argmax(stops - starts))
    return int(starts[best]), int(stops[best])


def out_of_view(hidden: int, behind: int, frames: int, *, sampled: bool = False) -> Failure:
    """``outside: reject``: a track with hidden frames, behind the camera or outside the image
    (``sampled``: counted among the frames of a first, sparse pass)."""
    of = f'{frames} sampled frames' if sampled else f'{frames} frames'
    if behind:
        return Failure('behind_camera', f'{behind} of {of}')
    return Failure('left_image', f'{hidden} of {of} outside the image')


def visible_run(visible: np.ndarray, in_front: np.ndarray, checks: ChecksConfig
                ) -> Failure | tuple[int, int]:
    """``outside: longest_run``: the ``[start, stop)`` frames of a partly hidden track that
    are kept (its longest visible run, if it has at least ``min_frames``), or why not."""
    start, stop = longest_run(visible)
    reason = 'behind_camera' if not in_front[int(visible.argmin())] else 'left_image'
    if stop - start < checks.min_frames:
        return Failure(reason, f'longest visible run {stop - start} frames')
    return start, stop


@dataclass
class TrackStats:
    """Per-track statistics of L concatenated tracks (see stages.Tracks)."""

    bad: list[int]  # [L] frames with a non-finite value
    hidden: list[int]  # [L] frames not visible
    behind: list[int]  # [L] frames behind the camera
    z_min_m: list[float]  # [L] lowest world z, m
    step_max_px: list[float]  # [L] largest frame-to-frame step, px
    step_px: np.ndarray  # [N] step into each frame (0 at a track's first frame)

    @classmethod
    def of(cls, points_world: np.ndarray, uv_px: np.ndarray, in_front: np.ndarray,
           visible: np.ndarray, finite_frames: np.ndarray, starts: np.ndarray) -> TrackStats:
        step = np.zeros(len(uv_px))
        du = np.diff(uv_px, axis=0)
        step[1:] = np.sqrt(du[:, 0] * du[:, 0] + du[:, 1] * du[:, 1])
        step[starts] = 0.0  # the first frame of a track has no step
        return cls(np.add.reduceat(~finite_frames, starts).tolist(),
                   np.add.reduceat(~visible, starts).tolist(),
                   np.add.reduceat(~in_front, starts).tolist(),
                   np.minimum.reduceat(points_world[:, 2], starts).tolist(),
                   np.maximum.reduceat(step, starts).tolist(), step)


def judge_tracks(checks: ChecksConfig, stats: TrackStats, starts: np.ndarray,
                 counts: np.ndarray, points_world: np.ndarray, in_front: np.ndarray,
                 visible: np.ndarray, fps: np.ndarray) -> list[Failure | Kept]:
    """Every check on every track ``j``: its Failure or the frames it keeps.

    ``fps [L]`` converts the frames cut from a track's start into seconds.
    """
    out: list[Failure | Kept] = []
    for j, (first, n) in enumerate(zip(starts.tolist(), counts.tolist(), strict=True)):
        stop, skipped = first + n, 0.0
        failure = finite(stats.bad[j])
        if failure is not None:
            out.append(failure)
            continue
        z, largest = stats.z_min_m[j], stats.step_max_px[j]
        if stats.hidden[j] and checks.outside == 'reject':
            out.append(out_of_view(stats.hidden[j], stats.behind[j], n))
            continue
        if stats.hidden[j]:
            run = visible_run(visible[first:stop], in_front[first:stop], checks)
            if isinstance(run, Failure):
                out.append(run)
                continue
            skipped = run[0] / float(fps[j])
            first, stop = first + run[0], first + run[1]
            z = float(points_world[first:stop, 2].min())
            largest = float(stats.step_px[first + 1:stop].max()) if stop - first > 1 else 0.0
        failure = (length(stop - first, checks) or altitude(z, checks)
                   or pixel_step(largest, checks))
        out.append(failure if failure is not None else Kept(first, stop, skipped))
    return out
