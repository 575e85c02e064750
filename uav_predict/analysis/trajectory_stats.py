"""Motion statistics of image-space tracks and divergences between two sets of tracks.

The instrument behind the sim-to-real comparison: per-frame speed, acceleration and turning
angle, and the length of each track, pooled over a set of tracks, then compared between two
sets with the Jensen-Shannon divergence on shared bins and the 1-D Wasserstein distance.

Storage convention: a track is ``[T, 2]`` image coordinates in pixels, ``(u, v)`` with u to
the right and v down, one row per consecutive frame (no gaps, no NaN). Quantities are per
frame, not per second, because the real annotations carry no reliable frame rate:

- ``speed``: ``|x[t+1] - x[t]|`` in px/frame, ``T - 1`` values per track.
- ``acceleration``: ``|x[t+1] - 2 x[t] + x[t-1]|`` in px/frame^2, ``T - 2`` values per track.
- ``turning``: absolute angle between consecutive displacements in rad/frame, only where both
  displacements are at least ``min_step_px`` long (the heading of a near-still target is
  label noise, not motion).
- ``track_length``: frames of consecutive presence, one value per track.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import jensenshannon
from scipy.stats import wasserstein_distance

from uav_common.configuration import require
from uav_predict.data.windows import complete_track
from uav_predict.errors import UavPredictError

QUANTITIES = ('speed', 'acceleration', 'turning', 'track_length')
"""The compared quantities, in report order."""

UNITS = {
    'speed': 'px/frame',
    'acceleration': 'px/frame^2',
    'turning': 'rad/frame',
    'track_length': 'frames',
}

LABELS = {
    'speed': 'speed',
    'acceleration': 'acceleration (2nd difference)',
    'turning': 'turning angle',
    'track_length': 'track length',
}

LOG_SCALE = {'speed': True, 'acceleration': True, 'turning': True, 'track_length': True}
"""Whether a quantity is binned on a log axis (all are heavy-tailed and non-negative)."""


@dataclass(frozen=True)
class StatisticsConfig:
    """How the statistics are computed and binned.

    Attributes:
        min_step_px: Displacements shorter than this give no turning angle.
        bins: Number of shared histogram bins per quantity.
        log_floor_speed, log_floor_acceleration, log_floor_turning, log_floor_track_length:
            Per quantity, the lower edge of the log-spaced bins; smaller values (exact zeros,
            common in interpolated labels) fall into one bin ``[0, floor)``.
    """

    min_step_px: float = 1.0
    bins: int = 40
    log_floor_speed: float = 0.1
    log_floor_acceleration: float = 0.1
    log_floor_turning: float = 0.001
    log_floor_track_length: float = 1.0

    def __post_init__(self) -> None:
        require(math.isfinite(self.min_step_px) and self.min_step_px >= 0.0, 'min_step_px',
                self.min_step_px, 'a finite number >= 0')
        require(isinstance(self.bins, int) and self.bins >= 2, 'bins', self.bins,
                'an integer >= 2')
        for name in QUANTITIES:
            value = self.log_floor(name)
            require(math.isfinite(value) and value > 0.0, f'log_floor_{name}', value,
                    'a finite number > 0')

    def log_floor(self, quantity: str) -> float:
        return float(getattr(self, f'log_floor_{quantity}'))


@dataclass(frozen=True)
class TrajectoryStatistics:
    """Pooled per-frame and per-track quantities of a set of tracks (see module docstring).

    Attributes:
        speed: ``[S]`` px/frame.
        acceleration: ``[A]`` px/frame^2.
        turning: ``[C]`` rad/frame, in ``[0, pi]``.
        track_length: ``[N]`` frames.
    """

    speed: np.ndarray
    acceleration: np.ndarray
    turning: np.ndarray
    track_length: np.ndarray

    def values(self, quantity: str) -> np.ndarray:
        if quantity not in QUANTITIES:
            msg = f'unknown quantity {quantity!r} (known: {", ".join(QUANTITIES)})'
            raise UavPredictError(msg)
        return getattr(self, quantity)


@dataclass(frozen=True)
class Divergence:
    """How far apart two samples of one quantity are.

    Attributes:
        quantity: One of :data:`QUANTITIES`.
        count_a, count_b: Sample sizes.
        median_a, median_b: Medians, in the quantity's unit.
        zero_fraction_a, zero_fraction_b: Share of values below the log floor (mostly exact
            zeros: frames without any motion).
        js_divergence_bits: Jensen-Shannon divergence of the histograms on shared bins, base 2
            (0 for identical histograms, 1 for disjoint ones).
        wasserstein: 1-D Wasserstein (earth mover's) distance, in the quantity's unit.
    """

    quantity: str
    count_a: int
    count_b: int
    median_a: float
    median_b: float
    zero_fraction_a: float
    zero_fraction_b: float
    js_divergence_bits: float
    wasserstein: float

    @property
    def unit(self) -> str:
        return UNITS[self.quantity]


def split_present_runs(centers_px: np.ndarray, *, min_length: int = 1) -> list[np.ndarray]:
    """Split a per-frame series with NaN where the target is absent into runs of presence.

    Args:
        centers_px: ``[F, 2]`` image positions, px; a row with any NaN is an absent frame.
        min_length: Runs shorter than this many frames are dropped.

    Returns:
        The runs in frame order, each ``[T, 2]`` px with ``T >= min_length``, as copies.
    """
    centers_px = np.asarray(centers_px, dtype=float)
    if centers_px.ndim != 2 or centers_px.shape[1] != 2:
        msg = f'centers must have shape [F, 2], got {centers_px.shape}'
        raise UavPredictError(msg)
    present = np.isfinite(centers_px).all(axis=1)
    # Edges of the True stretches: +1 where a run starts, -1 one past where it ends.
    edges = np.diff(np.concatenate([[0], present.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    stops = np.flatnonzero(edges == -1)
    return [centers_px[a:b].copy() for a, b in zip(starts, stops, strict=True)
            if b - a >= max(min_length, 1)]


def turning_angles_rad(track: np.ndarray, *, min_step_px: float = 1.0) -> np.ndarray:
    """Absolute turning angle between consecutive displacements of one ``[T, 2]`` track.

    Returns:
        ``[C]`` rad in ``[0, pi]``, ``C <= T - 2``: only pairs of displacements that are both
        at least ``min_step_px`` long.
    """
    steps = np.diff(track, axis=0)  # [T-1, 2] px
    if len(steps) < 2:
        return np.zeros(0)
    a, b = steps[:-1], steps[1:]
    cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    dot = (a * b).sum(axis=1)
    lengths = np.linalg.norm(steps, axis=1)
    # A zero-length step has no heading at all, whatever min_step_px says.
    long_enough = (lengths >= min_step_px) & (lengths > 0)
    moving = long_enough[:-1] & long_enough[1:]
    return np.abs(np.arctan2(cross[moving], dot[moving]))


def compute_statistics(tracks: Sequence[np.ndarray],
                       config: StatisticsConfig | None = None) -> TrajectoryStatistics:
    """Pool speed, acceleration, turning angle and length over ``tracks`` (each ``[T, 2]`` px).

    Raises:
        UavPredictError: If a track is not ``[T, 2]`` or holds NaN / infinite values.
    """
    config = config or StatisticsConfig()
    speed, accel, turning, lengths = [], [], [], []
    for index, raw in enumerate(tracks):
        track = complete_track(raw, index, non_finite=(
            'contains NaN or infinite positions; split it into runs of present frames first '
            '(split_present_runs)'))
        lengths.append(len(track))
        speed.append(np.linalg.norm(np.diff(track, axis=0), axis=1))
        accel.append(np.linalg.norm(np.diff(track, n=2, axis=0), axis=1))
        turning.append(turning_angles_rad(track, min_step_px=config.min_step_px))

    def pooled(parts: list[np.ndarray]) -> np.ndarray:
        return np.concatenate(parts) if parts else np.zeros(0)

    return TrajectoryStatistics(speed=pooled(speed), acceleration=pooled(accel),
                                turning=pooled(turning),
                                track_length=np.asarray(lengths, dtype=float))


def shared_bins(samples: Sequence[np.ndarray], *, bins: int, log: bool,
                floor: float) -> np.ndarray:
    """Bin edges covering every sample in ``samples``, the same for all of them.

    With ``log``, the edges are ``[0, floor, ..., max]`` with log spacing above ``floor``, so
    exact zeros land in the first bin instead of being lost on a log axis.

    Returns:
        ``[bins + 1]`` increasing edges.
    """
    finite = [np.asarray(s, dtype=float) for s in samples if len(s)]
    if not finite:
        msg = 'cannot bin an empty sample'
        raise UavPredictError(msg)
    union = np.concatenate(finite)
    low, high = float(union.min()), float(union.max())
    if log:
        if low < 0:
            msg = f'log bins need non-negative values, got minimum {low}'
            raise UavPredictError(msg)
        top = max(high, floor * 10.0) * (1.0 + 1e-9)
        return np.concatenate([[0.0], np.geomspace(floor, top, bins)])
    if high <= low:
        high = low + 1.0
    return np.linspace(low, high * (1.0 + 1e-9) if high > 0 else high + 1e-9, bins + 1)


def histogram(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """``[len(edges) - 1]`` probabilities of ``values`` on ``edges`` (summing to 1)."""
    counts, _ = np.histogram(values, bins=edges)
    total = counts.sum()
    if total == 0:
        msg = 'no value falls into the bins'
        raise UavPredictError(msg)
    return counts / total


def js_divergence_bits(a: np.ndarray, b: np.ndarray, edges: np.ndarray) -> float:
    """Jensen-Shannon divergence (base 2, in [0, 1]) of two samples on shared ``edges``."""
    # scipy returns the JS *distance*, the square root of the divergence.
    distance = jensenshannon(histogram(a, edges), histogram(b, edges), base=2.0)
    return float(distance) ** 2


def divergence(quantity: str, a: np.ndarray, b: np.ndarray,
               config: StatisticsConfig | None = None) -> Divergence:
    """Compare two samples of one quantity (see :class:`Divergence`).

    Raises:
        UavPredictError: If either sample is empty or holds NaN.
    """
    config = config or StatisticsConfig()
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    for name, sample in (('first', a), ('second', b)):
        if sample.size == 0:
            msg = f'cannot compare {quantity}: the {name} sample is empty'
            raise UavPredictError(msg)
        if not np.isfinite(sample).all():
            msg = f'cannot compare {quantity}: the {name} sample contains NaN or infinity'
            raise UavPredictError(msg)
    floor = config.log_floor(quantity)
    edges = shared_bins([a, b], bins=config.bins, log=LOG_SCALE[quantity], floor=floor)
    return Divergence(
        quantity=quantity, count_a=int(a.size), count_b=int(b.size),
        median_a=float(np.median(a)), median_b=float(np.median(b)),
        zero_fraction_a=float(np.mean(a < floor)), zero_fraction_b=float(np.mean(b < floor)),
        js_divergence_bits=js_divergence_bits(a, b, edges),
        wasserstein=float(wasserstein_distance(a, b)))


def compare_statistics(a: TrajectoryStatistics, b: TrajectoryStatistics,
                       config: StatisticsConfig | None = None) -> list[Divergence]:
    """One :class:`Divergence` per quantity in :data:`QUANTITIES` that both sides have."""
    results = []
    for quantity in QUANTITIES:
        va, vb = a.values(quantity), b.values(quantity)
        if va.size and vb.size:
            results.append(divergence(quantity, va, vb, config))
    return results
