"""Trajectory alignment and learned motion prototypes (after Hug et al., IEEE Access 2021).

The paper's "Diversity Analysis": cut every track into fixed-length sub-sequences, align them
so that only their *shape* is left, and quantise the aligned set with learning vector
quantisation into a few prototypes; the share of samples per prototype describes a dataset's
motion patterns (constant velocity, curves, acceleration, near-stationary).

Alignment of ``x [L, 2]`` px (image frame: u right, v down): subtract ``x[0]``; rotate so the
first-to-last direction lies along +x (handedness kept: aligned +y is the image's "down"
side); divide by the scale (``'path'`` length by default, ``'chord'``, or ``'none'``),
clamped below at ``min_scale_px`` so near-stationary samples stay near the origin.
Prototypes: k-means++ seeding, then mini-batch winner-take-all competitive learning with a
decaying rate; prototypes that win nothing are re-seeded; several restarts, the lowest
quantisation error wins. Pure numpy, reproducible from the ``numpy.random.Generator`` passed
in. Details: docs/EVALUATION.md ("Diagnostics").
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from uav_common.configuration import require
from uav_predict.data.windows import complete_track
from uav_predict.errors import UavPredictError

logger = logging.getLogger(__name__)

SCALES = ('path_length', 'chord', 'none')
MAX_LENGTH = 1_000_000
"""Most frames per sub-sequence: nine hours at 30 fps, longer than any annotated video."""


@dataclass(frozen=True)
class PrototypeConfig:
    """Sub-sequence cutting, alignment and learning vector quantisation parameters.

    Attributes:
        length: Frames per sub-sequence (the paper's 8 observed + 12 future; at most
            :data:`MAX_LENGTH`).
        stride: Frames between the starts of consecutive sub-sequences of one track.
        prototypes: Number of prototypes to learn.
        scale: Scale normalisation, one of ``'path_length'``, ``'chord'``, ``'none'``.
        min_scale_px: Lower clamp of the scale (see module docstring), px.
        epochs: Passes over the (sub-sampled) training set per restart.
        batch_size: Samples per competitive-learning step.
        learning_rate_start: Winner-take-all rate at the first step.
        learning_rate_end: Rate at the last step (decayed exponentially in between).
        restarts: Independent seeded fits; the lowest quantisation error is kept.
        max_fit_samples: At most this many randomly chosen samples train the prototypes (all
            samples are still assigned); bounds the run time on large datasets.
    """

    length: int = 20
    stride: int = 5
    prototypes: int = 8
    scale: str = 'path_length'
    min_scale_px: float = 5.0
    epochs: int = 15
    batch_size: int = 256
    learning_rate_start: float = 0.5
    learning_rate_end: float = 0.002
    restarts: int = 3
    max_fit_samples: int = 20000

    def __post_init__(self) -> None:
        def positive_int(name: str, minimum: int = 1) -> None:
            value = getattr(self, name)
            require(isinstance(value, int) and not isinstance(value, bool) and value >= minimum,
                    name, value, f'an integer >= {minimum}')

        positive_int('length', 3)
        require(self.length <= MAX_LENGTH, 'length', self.length,
                f'an integer from 3 to {MAX_LENGTH}')
        positive_int('stride')
        positive_int('prototypes')
        positive_int('epochs')
        positive_int('batch_size')
        positive_int('restarts')
        positive_int('max_fit_samples')
        require(self.scale in SCALES, 'scale', self.scale, f'one of {", ".join(SCALES)}')
        require(math.isfinite(self.min_scale_px) and self.min_scale_px > 0.0, 'min_scale_px',
                self.min_scale_px, 'a finite number > 0')
        require(0.0 < self.learning_rate_start <= 1.0, 'learning_rate_start',
                self.learning_rate_start, 'in (0, 1]')
        require(0.0 < self.learning_rate_end <= self.learning_rate_start, 'learning_rate_end',
                self.learning_rate_end, f'in (0, learning_rate_start={self.learning_rate_start}]')


@dataclass(frozen=True)
class SubSequences:
    """Fixed-length windows cut from a list of tracks.

    Attributes:
        points_px: ``[N, L, 2]`` image positions, px.
        track: ``[N]`` index of the source track in the input list.
        start_frame: ``[N]`` first frame of each window within its track.
    """

    points_px: np.ndarray
    track: np.ndarray
    start_frame: np.ndarray

    def __len__(self) -> int:
        return int(self.points_px.shape[0])


@dataclass(frozen=True)
class Aligned:
    """Sub-sequences after translation, rotation and scale normalisation.

    Attributes:
        points: ``[N, L, 2]`` aligned positions (unitless, or px with ``scale='none'``).
        angle_rad: ``[N]`` image-frame direction of travel that was rotated onto +x
            (atan2 of the first-to-last displacement in (u, v)).
        scale_px: ``[N]`` the raw scale (path length or chord, px) before clamping.
        divisor_px: ``[N]`` what the sample was actually divided by (1 with ``'none'``).
    """

    points: np.ndarray
    angle_rad: np.ndarray
    scale_px: np.ndarray
    divisor_px: np.ndarray

    def __len__(self) -> int:
        return int(self.points.shape[0])


@dataclass(frozen=True)
class Prototypes:
    """Learned prototypes, ordered by decreasing share of the training samples.

    Attributes:
        points: ``[K, L, 2]`` prototype shapes in the aligned frame.
        quantisation_error: Mean squared distance of a training sample to its prototype.
    """

    points: np.ndarray
    quantisation_error: float

    @property
    def count(self) -> int:
        return int(self.points.shape[0])

    def assign(self, aligned: Aligned | np.ndarray) -> np.ndarray:
        """``[N]`` index of the nearest prototype of each aligned sample (Euclidean)."""
        points = aligned.points if isinstance(aligned, Aligned) else np.asarray(aligned)
        if points.ndim != 3 or points.shape[1:] != self.points.shape[1:]:
            msg = (f'aligned samples of shape {points.shape} do not match prototypes of '
                   f'shape {self.points.shape}')
            raise UavPredictError(msg)
        if len(points) == 0:
            return np.zeros(0, dtype=int)
        return _nearest(points.reshape(len(points), -1), self.points.reshape(self.count, -1))[0]

    def shares(self, assignment: np.ndarray) -> np.ndarray:
        """``[K]`` fraction of the assigned samples per prototype (zeros for no samples)."""
        counts = np.bincount(assignment, minlength=self.count).astype(float)
        total = counts.sum()
        return counts / total if total else counts

    def labels(self) -> list[str]:
        """A descriptive motion label per prototype (see :func:`describe_shape`)."""
        return [describe_shape(p) for p in self.points]


def cut_subsequences(tracks: Sequence[np.ndarray], *, length: int = 20,
                     stride: int = 5) -> SubSequences:
    """Cut every ``[T, 2]`` px track into windows of ``length`` frames, ``stride`` apart.

    Tracks shorter than ``length`` give no window.

    Raises:
        UavPredictError: If a track is not ``[T, 2]`` or contains NaN / infinity.
    """
    if length < 2 or stride < 1:
        msg = f'length must be >= 2 and stride >= 1, got length={length}, stride={stride}'
        raise UavPredictError(msg)
    windows, owners, starts = [], [], []
    for index, raw in enumerate(tracks):
        track = complete_track(raw, index)
        if len(track) < length:
            continue
        # a step beyond the track gives the same starts; beyond int64, numpy could not take it
        first = np.arange(0, len(track) - length + 1, min(stride, len(track)))
        windows.append(np.lib.stride_tricks.sliding_window_view(track, length, axis=0)
                       [first].transpose(0, 2, 1))
        owners.append(np.full(len(first), index))
        starts.append(first)
    if not windows:
        return SubSequences(np.zeros((0, length, 2)), np.zeros(0, dtype=int),
                            np.zeros(0, dtype=int))
    return SubSequences(np.concatenate(windows), np.concatenate(owners),
                        np.concatenate(starts))


def align(points_px: np.ndarray, *, scale: str = 'path_length',
          min_scale_px: float = 5.0) -> Aligned:
    """Translate, rotate and scale-normalise ``[N, L, 2]`` px sub-sequences (module docstring).

    Invariances: translating or rotating a sample in the image plane does not change its
    aligned form; scaling it by ``a`` does not either while its scale stays above
    ``min_scale_px`` (only ``scale_px`` is multiplied by ``a``).
    """
    if scale not in SCALES:
        msg = f'unknown scale normalisation {scale!r} (known: {", ".join(SCALES)})'
        raise UavPredictError(msg)
    points_px = np.asarray(points_px, dtype=float)
    if points_px.ndim != 3 or points_px.shape[2] != 2 or points_px.shape[1] < 2:
        msg = f'sub-sequences must have shape [N, L>=2, 2], got {points_px.shape}'
        raise UavPredictError(msg)
    if not np.isfinite(points_px).all():
        msg = 'sub-sequences contain NaN or infinite positions'
        raise UavPredictError(msg)
    shifted = points_px - points_px[:, :1, :]  # [N, L, 2] px, first point at the origin
    chord = shifted[:, -1, :]  # [N, 2] px
    angle = np.arctan2(chord[:, 1], chord[:, 0])  # 0 for a zero chord: nothing to rotate
    c, s = np.cos(angle), np.sin(angle)
    # Rotation by -angle: the first-to-last direction goes onto +x.
    x = c[:, None] * shifted[..., 0] + s[:, None] * shifted[..., 1]
    y = -s[:, None] * shifted[..., 0] + c[:, None] * shifted[..., 1]
    rotated = np.stack([x, y], axis=-1)  # [N, L, 2] px
    if scale == 'chord':
        raw = np.linalg.norm(chord, axis=1)
    else:  # 'path_length', also reported (not applied) with 'none'
        raw = np.linalg.norm(np.diff(points_px, axis=1), axis=2).sum(axis=1)
    divisor = np.ones(len(points_px)) if scale == 'none' else np.maximum(raw, min_scale_px)
    return Aligned(points=rotated / divisor[:, None, None], angle_rad=angle, scale_px=raw,
                   divisor_px=divisor)


def _nearest(x: np.ndarray, prototypes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index ``[N]`` and squared distance ``[N]`` of the nearest of ``[K, D]`` prototypes."""
    d2 = ((x * x).sum(axis=1)[:, None] - 2.0 * x @ prototypes.T
          + (prototypes * prototypes).sum(axis=1)[None, :])  # [N, K]
    winner = d2.argmin(axis=1)
    return winner, np.maximum(d2[np.arange(len(x)), winner], 0.0)


def _kmeans_plus_plus(x: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """``[count, D]`` seeds drawn with D^2 weighting (Arthur and Vassilvitskii 2007)."""
    seeds = [x[rng.integers(len(x))]]
    d2 = ((x - seeds[0]) ** 2).sum(axis=1)
    for _ in range(1, count):
        total = d2.sum()
        # All samples identical to a seed: any sample will do.
        pick = rng.choice(len(x), p=d2 / total) if total > 0 else rng.integers(len(x))
        seeds.append(x[pick])
        d2 = np.minimum(d2, ((x - x[pick]) ** 2).sum(axis=1))
    return np.array(seeds)


def _competitive_learning(x: np.ndarray, prototypes: np.ndarray, config: PrototypeConfig,
                          rng: np.random.Generator) -> np.ndarray:
    """Mini-batch winner-take-all updates with a decaying rate (module docstring)."""
    prototypes = prototypes.copy()
    n = len(x)
    batch = min(config.batch_size, n)
    steps_per_epoch = math.ceil(n / batch)
    total = config.epochs * steps_per_epoch
    decay = (config.learning_rate_end / config.learning_rate_start) ** (1.0 / max(total - 1, 1))
    step = 0
    for _ in range(config.epochs):
        order = rng.permutation(n)
        wins = np.zeros(len(prototypes), dtype=int)
        for first in range(0, n, batch):
            rate = config.learning_rate_start * decay**step
            step += 1
            chunk = x[order[first:first + batch]]
            winner, _ = _nearest(chunk, prototypes)
            counts = np.bincount(winner, minlength=len(prototypes))
            wins += counts
            sums = np.zeros_like(prototypes)
            np.add.at(sums, winner, chunk)
            won = counts > 0
            means = sums[won] / counts[won, None]
            move = 1.0 - (1.0 - rate) ** counts[won]
            prototypes[won] += move[:, None] * (means - prototypes[won])
        dead = np.flatnonzero(wins == 0)
        if dead.size:
            # Re-seed unused prototypes where the current ones represent the data worst.
            _, d2 = _nearest(x, prototypes)
            for k in dead:
                total_d2 = d2.sum()
                pick = rng.choice(n, p=d2 / total_d2) if total_d2 > 0 else rng.integers(n)
                prototypes[k] = x[pick]
                d2[pick] = 0.0
    return prototypes


def fit_prototypes(aligned: Aligned | np.ndarray, config: PrototypeConfig | None = None, *,
                   rng: np.random.Generator) -> Prototypes:
    """Learn ``config.prototypes`` prototypes of ``[N, L, 2]`` aligned samples.

    Raises:
        UavPredictError: If there are fewer samples than prototypes, or the sample length
            does not match ``config.length``.
    """
    config = config or PrototypeConfig()
    points = aligned.points if isinstance(aligned, Aligned) else np.asarray(aligned, float)
    if points.ndim != 3 or points.shape[2] != 2:
        msg = f'aligned samples must have shape [N, L, 2], got {points.shape}'
        raise UavPredictError(msg)
    n, length, _ = points.shape
    if length != config.length:
        msg = f'aligned samples have {length} frames but config.length is {config.length}'
        raise UavPredictError(msg)
    if n < config.prototypes:
        msg = (f'{n} sub-sequences of {length} frames are too few to learn '
               f'{config.prototypes} prototypes (use shorter --length or more data)')
        raise UavPredictError(msg)
    x = points.reshape(n, -1)  # [N, 2L]
    if n > config.max_fit_samples:
        x = x[rng.choice(n, config.max_fit_samples, replace=False)]
    best: np.ndarray | None = None
    best_error = math.inf
    for restart in range(config.restarts):
        seeds = _kmeans_plus_plus(x, config.prototypes, rng)
        learned = _competitive_learning(x, seeds, config, rng)
        error = float(_nearest(x, learned)[1].mean())
        logger.debug('restart %d: quantisation error %.6g', restart, error)
        if error < best_error:
            best, best_error = learned, error
    assert best is not None
    # Order by share, largest first, so figures and tables read the same way every run.
    counts = np.bincount(_nearest(x, best)[0], minlength=config.prototypes)
    order = np.argsort(-counts, kind='stable')
    return Prototypes(points=best[order].reshape(config.prototypes, length, 2),
                      quantisation_error=best_error)


def describe_shape(points: np.ndarray, *, curve_deg: float = 20.0, reversal_deg: float = 120.0,
                   speed_ratio: float = 1.3, still_fraction: float = 0.35) -> str:
    """A descriptive motion label for one ``[L, 2]`` aligned shape (prototype).

    The heading change is the angle between the displacement over the first half
    (``p[0] -> p[L // 2]``) and over the second half (``p[L // 2] -> p[-1]``); positions, not
    single steps, so the tiny steps of a slow end do not decide it. Labels, first match wins:

    - ``'near-stationary'``: the shape's path length is below ``still_fraction`` (in units of
      the normalised scale), i.e. mostly samples clamped by ``min_scale_px``;
    - ``'reversal'``: the heading changes by more than ``reversal_deg``;
    - ``'curve (left)'`` / ``'curve (right)'``, as seen on screen (v down): by more than
      ``curve_deg``;
    - ``'acceleration'`` / ``'deceleration'``: the mean step of the last third is more than
      ``speed_ratio`` times longer / shorter than that of the first third;
    - ``'constant'`` otherwise.

    A heuristic for titles and tables, not part of the learning.
    """
    points = np.asarray(points, dtype=float)
    steps = np.diff(points, axis=0)  # [L-1, 2]
    if np.linalg.norm(steps, axis=1).sum() < still_fraction:
        return 'near-stationary'
    middle = len(points) // 2
    head, tail = points[middle] - points[0], points[-1] - points[middle]
    # The image frame has v down, so a negative cross product is a counter-clockwise (left)
    # turn on screen.
    cross = head[0] * tail[1] - head[1] * tail[0]
    turn_deg = math.degrees(math.atan2(-cross, float(head @ tail)))
    if abs(turn_deg) > reversal_deg:
        return 'reversal'
    if turn_deg > curve_deg:
        return 'curve (left)'
    if turn_deg < -curve_deg:
        return 'curve (right)'
    third = max(len(steps) // 3, 1)
    first = np.linalg.norm(steps[:third], axis=1).mean()
    last = np.linalg.norm(steps[-third:], axis=1).mean()
    if last > speed_ratio * first:
        return 'acceleration'
    if first > speed_ratio * last:
        return 'deceleration'
    return 'constant'
