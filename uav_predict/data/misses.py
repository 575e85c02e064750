"""Synthetic missed detections, for evaluating a predictor as a real detector feeds it.

A :class:`Misses` hides detections of a track reproducibly: independent misses at ``rate``,
or, with ``mean_burst``, bursts from a two-state Gilbert-Elliott process (a detected and a
missed state) with the same overall rate and bursts of that mean length. The first frame of
every run of present frames is never hidden (a track starts on a detection), and no run of
hidden frames is longer than ``max_run`` (the tracker's ``max_coast_frames``), so every frame
that has a target in truth is reached by a live track. The hidden frames of a track depend
only on the seed and the track's name, so the converter's bags and ``uav-predict evaluate``
hide the same frames. :func:`window_misses` draws misses of the same kind in training windows
(``AugmentConfig.miss_fraction``). Details: docs/MISSED_DETECTIONS.md.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from uav_common.configuration import require
from uav_predict.errors import EvaluationError
from uav_predict.track_types import TrackerConfig

#: Largest miss rate accepted (a detector that misses more is not bridged by 12 frames).
MAX_RATE = 0.9


@dataclass(frozen=True)
class Misses:
    """How detections are hidden (see the module docstring).

    Attributes:
        rate: Share of the frames hidden, in ``[0, MAX_RATE]``.
        mean_burst: Mean length of a run of hidden frames (Gilbert-Elliott), or None for
            independent misses.
        seed: Seed of every track's draw (with its name).
        max_run: Longest run of hidden frames (default: the tracker's ``max_coast_frames``).
    """

    rate: float
    mean_burst: float | None = None
    seed: int = 0
    max_run: int = TrackerConfig().max_coast_frames

    def __post_init__(self) -> None:
        require(isinstance(self.rate, int | float) and 0.0 <= self.rate <= MAX_RATE, 'rate',
                self.rate, f'a number in [0, {MAX_RATE}]')
        if self.mean_burst is not None:
            require(isinstance(self.mean_burst, int | float)
                    and 1.0 <= self.mean_burst <= self.max_run, 'mean_burst', self.mean_burst,
                    f'a number in [1, {self.max_run}]')
            require(self.rate <= 0.0 or self._enter_burst() <= 1.0, 'rate', self.rate,
                    f'a rate whose bursts of mean {self.mean_burst:g} fit between detections')
        require(isinstance(self.max_run, int) and self.max_run >= 1, 'max_run', self.max_run,
                'an integer >= 1')

    @classmethod
    def parse(cls, text: str, *, seed: int = 0,
              max_run: int = TrackerConfig().max_coast_frames) -> Misses:
        """``RATE`` or ``RATE:MEAN_BURST`` (e.g. ``0.2`` or ``0.2:3``).

        Raises:
            EvaluationError: One line naming what is wrong.
        """
        rate_text, _, burst_text = str(text).partition(':')
        try:
            rate = float(rate_text)
            burst = float(burst_text) if burst_text else None
        except ValueError:
            msg = f'--misses={text!r} is invalid: RATE[:MEAN_BURST], e.g. 0.2 or 0.2:3'
            raise EvaluationError(msg) from None
        try:
            return cls(rate, burst, seed, max_run)
        except ValueError as exc:
            msg = f'--misses={text!r} is invalid: {exc}'
            raise EvaluationError(msg) from None

    @property
    def label(self) -> str:
        """``20 % independent`` or ``20 % in bursts of mean 3``."""
        kind = ('independent' if self.mean_burst is None
                else f'in bursts of mean {self.mean_burst:g}')
        return f'{100 * self.rate:g} % {kind}'

    def _enter_burst(self) -> float:
        """Per frame, the chance that a detected frame is followed by a missed one."""
        assert self.mean_burst is not None
        return self.rate / (self.mean_burst * (1.0 - self.rate))

    def hidden(self, name: str, present: np.ndarray) -> np.ndarray:
        """``[F]`` True for the frames of the track ``name`` whose detection is hidden
        (only frames ``present`` in truth; see the module docstring)."""
        present = np.asarray(present, dtype=bool)
        F = present.size
        out = np.zeros(F, dtype=bool)
        if self.rate <= 0.0 or F == 0:
            return out
        key = zlib.crc32(name.encode('utf-8', 'surrogateescape'))
        draws = np.random.default_rng([self.seed, key]).random(F)
        wanted = draws < self.rate if self.mean_burst is None else self._bursts(draws)
        run = 0
        for t in range(F):
            if not present[t]:
                run = 0  # a real absence: the next present frame starts a run (kept)
                continue
            start = t == 0 or not present[t - 1]
            if wanted[t] and not start and run < self.max_run:
                out[t] = True
                run += 1
            else:
                run = 0
        return out

    def _bursts(self, draws: np.ndarray) -> np.ndarray:
        """The missed state of the Gilbert-Elliott chain driven by ``draws`` (uniform)."""
        assert self.mean_burst is not None
        enter, leave = self._enter_burst(), 1.0 / self.mean_burst
        state = draws[0] < self.rate  # the chain's stationary start
        out = np.zeros(draws.size, dtype=bool)
        for t in range(draws.size):
            if t:
                state = (draws[t] >= leave) if state else (draws[t] < enter)
            out[t] = state
        return out

    def apply(self, name: str, track_px: np.ndarray) -> np.ndarray:
        """``track_px [F, 2]`` with its hidden frames NaN (a copy)."""
        track = np.array(track_px, dtype=float)
        track[self.hidden(name, np.isfinite(track).all(axis=1))] = np.nan
        return track


def window_misses(rng: np.random.Generator, count: int, frames: int, fraction: float,
                  rate: tuple[float, float], burst: tuple[float, float]) -> np.ndarray:
    """``[W, T]`` True where a frame of ``count`` training windows of ``frames`` observed
    frames stays detected: the training counterpart of :class:`Misses`, vectorised over
    windows.

    A share ``fraction`` of the windows is given misses: per window a rate uniform in
    ``rate`` and a mean burst uniform in ``burst`` (frames), and a two-state Gilbert-Elliott
    chain with that rate and mean burst, started in its stationary distribution. The last
    frame is never missed (online, the model reads a window that ends on a detection) and at
    least two frames stay detected (a frame drawn uniformly among the others is kept when
    fewer are). Every draw is made for every window, so ``fraction`` does not shift the
    others.

    Args:
        rng: The random stream.
        count: ``W``.
        frames: ``T``, at least 2.
        fraction: Share of the windows with misses, in ``[0, 1]``.
        rate: ``(low, high)``, with ``high <= low_burst / (1 + low_burst)`` (the chain can
            then enter a burst often enough).
        burst: ``(low, high)`` mean burst length, frames, ``low >= 1``.
    """
    W, T = count, frames
    chosen = rng.random(W) < fraction
    r = rng.uniform(rate[0], rate[1], W)
    b = rng.uniform(burst[0], burst[1], W)
    draws = rng.random((W, T))
    keep = rng.integers(0, T - 1, W)  # the frame kept detected if fewer than two are left
    enter = r / (b * (1.0 - r))  # detected -> missed, per frame
    leave = 1.0 / b  # missed -> detected
    missed = np.empty((W, T), dtype=bool)
    missed[:, 0] = draws[:, 0] < r
    for t in range(1, T):
        missed[:, t] = np.where(missed[:, t - 1], draws[:, t] >= leave, draws[:, t] < enter)
    missed &= chosen[:, None]
    missed[:, -1] = False
    few = np.flatnonzero(T - missed.sum(axis=1) < 2)
    missed[few, keep[few]] = False
    return ~missed
