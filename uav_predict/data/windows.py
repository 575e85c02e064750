"""The evaluation protocol: which stretches of a track are scored, and which count as clean.

The same for real annotations, held-out synthetic data and the live ROS evaluator. A track
is per-frame image positions ``(u, v)`` px, NaN where the target is absent. A **window** is
``observed + future`` consecutive frames (default 8 + 12) in which the target is present in
*every* frame; windows start every ``stride`` frames (default 5) from the first frame of each
run of present frames, and none spans an absent frame. A window is **clean** when no second
difference ``|p[t+1] - 2 p[t] + p[t-1]|`` over all its frames exceeds ``clean_threshold_px``
(default 15 px). The horizons scored and the metrics: docs/EVALUATION.md.

Training uses a simpler cut (:func:`cut_training_windows`): complete synthetic tracks, no
presence or clean flags, the windows of a track ``stride`` frames apart.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from uav_common.configuration import require
from uav_predict.errors import EvaluationError, UavPredictError
from uav_predict.predictors.base import ImageFrames

HORIZONS = (8, 10, 12)
"""Horizons (frames after the last observation) reported in every table."""


@dataclass(frozen=True)
class WindowConfig:
    """How windows are cut (see the module docstring for the protocol).

    Attributes:
        observed: Observed frames per window.
        future: Future frames per window (at least the largest horizon scored).
        stride: Frames between window starts within a run of present frames.
        clean_threshold_px: Largest second-difference norm a clean window may contain, px.
    """

    observed: int = 8
    future: int = 12
    stride: int = 5
    clean_threshold_px: float = 15.0

    def __post_init__(self) -> None:
        require(isinstance(self.observed, int) and self.observed >= 1, 'observed',
                self.observed, 'an integer >= 1')
        require(isinstance(self.future, int) and self.future >= 1, 'future', self.future,
                'an integer >= 1')
        require(isinstance(self.stride, int) and self.stride >= 1, 'stride', self.stride,
                'an integer >= 1')
        require(isinstance(self.clean_threshold_px, int | float)
                and bool(np.isfinite(self.clean_threshold_px)) and self.clean_threshold_px > 0,
                'clean_threshold_px', self.clean_threshold_px, 'a finite number > 0')

    @property
    def length(self) -> int:
        """Frames per window."""
        return self.observed + self.future


# the keyword defaults below are the config's own: the protocol is written once
_DEFAULTS = WindowConfig()


@dataclass(frozen=True)
class Windows:
    """Windows cut from tracks, ready to be predicted and scored.

    Attributes:
        observed_px: ``[W, O, 2]`` observed positions, pixels, oldest first.
        future_px: ``[W, N, 2]`` the positions that followed, pixels.
        clean: ``[W]`` bool, True for windows in the ``clean`` subset.
        sequence: ``[W]`` name of the track each window was cut from.
        start_frame: ``[W]`` index of the first observed frame within its track.
        image_size_px: ``(width, height)`` per window's track (``[W, 2]``; ``(0, 0)`` when
            unknown).
        image_centre_px: ``[W, 2]`` the image centre of each window's track: the principal
            point of a synthetic camera, the middle of an annotated image, NaN when unknown.
    """

    observed_px: np.ndarray
    future_px: np.ndarray
    clean: np.ndarray
    sequence: np.ndarray
    start_frame: np.ndarray
    image_size_px: np.ndarray
    image_centre_px: np.ndarray

    def __len__(self) -> int:
        return int(self.observed_px.shape[0])

    def select(self, index: np.ndarray | slice) -> Windows:
        """A subset of the windows."""
        return Windows(self.observed_px[index], self.future_px[index], self.clean[index],
                       self.sequence[index], self.start_frame[index], self.image_size_px[index],
                       self.image_centre_px[index])

    def keys(self) -> np.ndarray:
        """``[W]`` int64 names of the windows: a CRC-32 of the track name and start frame.

        The same window has the same key in any order, subset or process (the evaluations
        seed each window's Monte-Carlo samples with it, offline and live alike).
        """
        return np.array([zlib.crc32(f'{name}\0{int(start)}'.encode())
                         for name, start in zip(self.sequence.tolist(),
                                                self.start_frame.tolist(), strict=True)],
                        dtype=np.int64)

    def frames(self) -> ImageFrames | None:
        """The windows' image frames, or None if any window's image is unknown."""
        known = (self.image_size_px[:, 0] > 0) & np.isfinite(self.image_centre_px).all(axis=1)
        if len(self) == 0 or not known.all():
            return None
        return ImageFrames(self.image_centre_px, self.image_size_px[:, 0])


def second_difference_norms(track_px: np.ndarray) -> np.ndarray:
    """``[..., T-2]`` Euclidean norms of the second differences of ``[..., T, 2]`` positions."""
    second = track_px[..., 2:, :] - 2.0 * track_px[..., 1:-1, :] + track_px[..., :-2, :]
    return np.linalg.norm(second, axis=-1)


def clean_mask(observed_px: np.ndarray, future_px: np.ndarray,
               clean_threshold_px: float = _DEFAULTS.clean_threshold_px) -> np.ndarray:
    """``[W]`` True where no second difference over observed + future frames exceeds the limit.

    This is the one definition of ``clean``; the live evaluator calls it with the points it
    collected so that both paths classify windows identically.

    Args:
        observed_px: ``[W, O, 2]`` pixels.
        future_px: ``[W, N, 2]`` pixels.
        clean_threshold_px: Largest allowed second-difference norm, pixels.
    """
    track = np.concatenate([observed_px, future_px], axis=1)  # [W, O+N, 2] px
    if track.shape[1] < 3:
        return np.ones(track.shape[0], dtype=bool)
    return np.all(second_difference_norms(track) <= clean_threshold_px, axis=1)


def window_starts(present: np.ndarray, length: int, stride: int) -> np.ndarray:
    """Start frames of the windows of ``length`` frames over a ``[F]`` bool presence mask
    (any ``stride >= 1``: one longer than a run gives its first window only)."""
    present = np.asarray(present, dtype=bool)
    padded = np.concatenate([[False], present, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    run_starts, run_ends = edges[0::2], edges[1::2]  # run = frames [start, end)
    # a step beyond the run gives the same starts; beyond int64, numpy could not take it
    starts = [np.arange(s, e - length + 1, min(stride, e - s)) for s, e in zip(
        run_starts.tolist(), run_ends.tolist(), strict=True)]
    return np.concatenate(starts).astype(np.int64) if starts else np.zeros(0, np.int64)


def complete_track(track: Any, index: int, *,
                   non_finite: str = 'contains NaN or infinite positions') -> np.ndarray:
    """``track`` as a ``[T, 2]`` float array with every point finite.

    Args:
        track: One track of image positions.
        index: Its position in the caller's list, for the error message.
        non_finite: What the error says of a track with a NaN or infinite point (callers add
            what they expect instead).

    Raises:
        UavPredictError: If the shape is not ``[T, 2]`` or a point is NaN or infinite.
    """
    array = np.asarray(track, dtype=float)
    if array.ndim != 2 or array.shape[1] != 2:
        msg = f'track {index} must have shape [T, 2], got {array.shape}'
        raise UavPredictError(msg)
    if not np.isfinite(array).all():
        msg = f'track {index} {non_finite}'
        raise UavPredictError(msg)
    return array


def _as_track(item: Any, position: int
              ) -> tuple[str, np.ndarray, tuple[int, int], tuple[float, float]]:
    """``(name, [F, 2] px, image size, image centre)`` of an annotated sequence, synthetic
    record or array (size ``(0, 0)`` and centre NaN when unknown)."""
    unknown = (float('nan'), float('nan'))
    if hasattr(item, 'centers_px'):
        width, height = (int(s) for s in item.image_size_px)
        centre = (width / 2.0, height / 2.0) if width > 0 and height > 0 else unknown
        return str(item.name), np.asarray(item.centers_px, float), (width, height), centre
    if hasattr(item, 'track_uv'):
        intrinsics = getattr(item, 'intrinsics', None)
        if intrinsics is None:
            size, centre = (0, 0), unknown
        else:
            size = (int(intrinsics.width_px), int(intrinsics.height_px))
            centre = (float(intrinsics.cx_px), float(intrinsics.cy_px))
        return f'synthetic_{int(item.index):06d}', np.asarray(item.track_uv, float), size, centre
    array = np.asarray(item, dtype=float)
    return f'track_{position}', array, (0, 0), unknown


def track_and_frame(item: Any, position: int) -> tuple[str, np.ndarray, ImageFrames | None]:
    """``(name, [F, 2] px, image frame or None)`` of one of :func:`cut_windows`' inputs
    (the frame of a ``B = 1`` batch: its centre and width, when known)."""
    name, track, size, centre = _as_track(item, position)
    if size[0] > 0 and np.isfinite(centre).all():
        return name, track, ImageFrames(np.array([centre], float), np.array([size[0]], float))
    return name, track, None


def cut_windows(sequences_or_tracks: Iterable[Any] | Sequence[Any],
                observed: int = _DEFAULTS.observed, future: int = _DEFAULTS.future,
                stride: int = _DEFAULTS.stride,
                clean_threshold_px: float = _DEFAULTS.clean_threshold_px) -> Windows:
    """Cut the protocol's windows from tracks (see the module docstring).

    Args:
        sequences_or_tracks: :class:`~uav_predict.data.annotations.AnnotatedSequence` objects,
            synthetic ``TrajectoryRecord`` objects (``track_uv``), or ``[F, 2]`` pixel arrays
            with NaN where absent.
        observed: Observed frames per window.
        future: Future frames per window.
        stride: Frames between window starts within a run of present frames.
        clean_threshold_px: Clean-subset limit on the second difference, pixels.

    Returns:
        All windows, in input order; possibly zero of them (the caller decides whether
        that is an error).

    Raises:
        ConfigError: On invalid window parameters.
        EvaluationError: On a track that is not ``[F, 2]``.
    """
    config = WindowConfig(observed=observed, future=future, stride=stride,
                          clean_threshold_px=clean_threshold_px)
    length = config.length
    chunks: list[np.ndarray] = []
    names: list[str] = []
    starts_all: list[np.ndarray] = []
    sizes: list[tuple[int, int]] = []
    centres: list[tuple[float, float]] = []
    for position, item in enumerate(sequences_or_tracks):
        name, track, size, centre = _as_track(item, position)
        if track.ndim != 2 or track.shape[1] != 2:
            msg = f'track {name!r} must be [F, 2] pixels, got shape {track.shape}'
            raise EvaluationError(msg)
        starts = window_starts(np.all(np.isfinite(track), axis=1), length, config.stride)
        if starts.size == 0:
            continue
        chunks.append(track[starts[:, None] + np.arange(length)])  # [w, L, 2] px
        names.extend([name] * starts.size)
        starts_all.append(starts)
        sizes.extend([size] * starts.size)
        centres.extend([centre] * starts.size)
    if chunks:
        stacked = np.concatenate(chunks)
        starts_arr = np.concatenate(starts_all)
    else:
        stacked = np.zeros((0, length, 2))
        starts_arr = np.zeros(0, np.int64)
    observed_px, future_px = stacked[:, :observed], stacked[:, observed:]
    return Windows(observed_px=observed_px, future_px=future_px,
                   clean=clean_mask(observed_px, future_px, config.clean_threshold_px),
                   sequence=np.asarray(names, dtype=object), start_frame=starts_arr,
                   image_size_px=np.asarray(sizes, dtype=np.int64).reshape(-1, 2),
                   image_centre_px=np.asarray(centres, dtype=float).reshape(-1, 2))


@dataclass(frozen=True)
class TrainingWindows:
    """Training windows cut from complete synthetic tracks (the evaluation's windows, with
    presence and clean flags, are :class:`Windows`).

    Attributes:
        observed_px: ``[W, T, 2]`` pixels.
        future_px: ``[W, N, 2]`` pixels.
        track: ``[W]`` index of the source track.
    """

    observed_px: np.ndarray
    future_px: np.ndarray
    track: np.ndarray

    def select(self, mask: np.ndarray) -> TrainingWindows:
        return TrainingWindows(self.observed_px[mask], self.future_px[mask], self.track[mask])

    def __len__(self) -> int:
        return int(self.track.shape[0])


def cut_training_windows(tracks: Sequence[np.ndarray], observed: int, horizon: int,
                         stride: int) -> TrainingWindows:
    """All windows of ``observed + horizon`` consecutive points, ``stride`` frames apart.

    Args:
        tracks: ``[T_i, 2]`` pixel tracks, every point finite; shorter ones give no windows.

    Raises:
        UavPredictError: On a track of the wrong shape or with non-finite points.
    """
    length = observed + horizon
    pieces, owners = [], []
    for index, track in enumerate(tracks):
        track = complete_track(
            track, index, non_finite='has non-finite points (synthetic tracks must be complete)')
        if track.shape[0] < length:
            continue
        view = np.lib.stride_tricks.sliding_window_view(track, length, axis=0)[::stride]
        pieces.append(view.transpose(0, 2, 1))  # [W_i, length, 2]
        owners.append(np.full(view.shape[0], index))
    if not pieces:
        return TrainingWindows(np.zeros((0, observed, 2)), np.zeros((0, horizon, 2)),
                               np.zeros(0, dtype=int))
    windows = np.concatenate(pieces)
    return TrainingWindows(windows[:, :observed].copy(), windows[:, observed:].copy(),
                           np.concatenate(owners))
