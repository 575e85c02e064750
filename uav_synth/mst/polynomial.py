"""Piecewise polynomials on per-segment normalised time, evaluable at many times at once.

Storage convention (as ``numpy.polynomial``: increasing powers): segment ``i`` of duration
``T_i = segment_times_s[i]`` is ``p_i(tau) = sum_j coefficients[i, j] * tau**j`` with
``tau = (t - breakpoints_s[i]) / T_i`` in [0, 1]. Parametrising every segment on unit time keeps
the coefficients of the same magnitude as the values for any segment duration (Richter et al.
2016). Derivatives with respect to real time follow from the chain rule:
``d^r p / dt^r = T_i^-r d^r p / dtau^r``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uav_common.errors import ConfigError


@lru_cache(maxsize=64)
def derivative_factors(degree: int, order: int) -> NDArray[np.float64]:
    """``j! / (j - order)!`` for ``j = 0..degree`` (0 where ``j < order``): [degree + 1]."""
    factors = np.array([math.perm(j, order) if j >= order else 0 for j in range(degree + 1)],
                       dtype=np.float64)
    factors.setflags(write=False)
    return factors


@lru_cache(maxsize=64)
def unit_cost_matrix(degree: int, order: int) -> NDArray[np.float64]:
    """Q with ``c' Q c = integral_0^1 (d^order p / dtau^order)^2 dtau``: [degree+1, degree+1]."""
    f = derivative_factors(degree, order)
    j = np.arange(degree + 1)
    power = j[:, None] + j[None, :] - 2 * order + 1
    with np.errstate(divide='ignore', invalid='ignore'):
        Q = np.where(power > 0, np.outer(f, f) / np.maximum(power, 1), 0.0)
    Q.setflags(write=False)
    return Q


def evaluate_gathered(coefficients: NDArray[np.float64], segment: NDArray[np.intp],
                      tau: NDArray[np.float64], duration_s: NDArray[np.float64],
                      derivative: int = 0) -> NDArray[np.float64]:
    """Horner evaluation of many (segment, tau) pairs: [T, D].

    Args:
        coefficients: [G, n+1, D] segment polynomials (any number of piecewise polynomials'
            segments stacked, in the storage convention of the module docstring).
        segment: [T] row of ``coefficients`` of each sample.
        tau: [T] normalised time of each sample in its segment.
        duration_s: [T] duration of each sample's segment (for the chain rule), s.
        derivative: Order r of the time derivative, 0 <= r <= n.

    Element-wise per sample, so a sample's value does not depend on the others (the batched
    generator relies on that).
    """
    n = coefficients.shape[1] - 1
    # Coefficients of d^r p / dtau^r, highest power first for Horner: [G, n+1-r, D].
    if derivative:
        coefficients = coefficients[:, derivative:, :] * derivative_factors(n, derivative)[
            derivative:, None]
    # Powers first, then dimension, then segment: every Horner step gathers one contiguous
    # [D, T] block (np.take into a reused buffer), 3x faster than gathering [T, n+1, D] rows.
    by_power = np.ascontiguousarray(coefficients.transpose(1, 2, 0))  # [n+1-r, D, G]
    acc = np.take(by_power[-1], segment, axis=1)  # [D, T]
    term = np.empty_like(acc)
    for j in range(by_power.shape[0] - 2, -1, -1):
        acc *= tau
        np.take(by_power[j], segment, axis=1, out=term, mode='clip')
        acc += term
    if derivative:
        acc *= duration_s ** -float(derivative)
    return np.ascontiguousarray(acc.T)


def _as_float_array(value: ArrayLike, name: str) -> NDArray[np.float64]:
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        msg = f'{name} must be numeric: {exc}'
        raise ConfigError(msg) from exc


@dataclass(frozen=True, eq=False)
class PiecewisePolynomial:
    """A D-dimensional piecewise polynomial of S segments; see the module docstring.

    Attributes:
        coefficients: [S, n+1, D], increasing powers of the normalised time tau.
        segment_times_s: [S] segment durations, all > 0.
        breakpoints_s: [S+1] segment start times, from 0 to ``duration_s``.
    """

    coefficients: NDArray[np.float64]
    segment_times_s: NDArray[np.float64]
    breakpoints_s: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        coefficients = _as_float_array(self.coefficients, 'coefficients')
        times = _as_float_array(self.segment_times_s, 'segment_times_s').reshape(-1)
        if coefficients.ndim == 2:  # one-dimensional values given as [S, n+1]
            coefficients = coefficients[:, :, None]
        if coefficients.ndim != 3 or coefficients.shape[0] == 0 or coefficients.shape[1] == 0:
            msg = f'coefficients must have shape [S >= 1, n+1, D], got {coefficients.shape}'
            raise ConfigError(msg)
        if times.shape != (coefficients.shape[0],):
            msg = (f'segment_times_s has {times.size} entries but coefficients describe '
                   f'{coefficients.shape[0]} segments')
            raise ConfigError(msg)
        if not np.all(np.isfinite(times)) or np.any(times <= 0):
            bad = int(np.flatnonzero(~(np.isfinite(times) & (times > 0)))[0])
            msg = (f'segment_times_s[{bad}]={float(times[bad])!r} is invalid: every segment time '
                   'must be finite and > 0')
            raise ConfigError(msg)
        if not np.all(np.isfinite(coefficients)):
            msg = 'coefficients contain NaN or infinite values'
            raise ConfigError(msg)
        coefficients = np.array(coefficients)  # own copy: frozen means frozen
        times = np.array(times)
        breakpoints = np.concatenate(([0.0], np.cumsum(times)))
        for array in (coefficients, times, breakpoints):
            array.setflags(write=False)
        object.__setattr__(self, 'coefficients', coefficients)
        object.__setattr__(self, 'segment_times_s', times)
        object.__setattr__(self, 'breakpoints_s', breakpoints)

    @classmethod
    def _trusted(cls, coefficients: NDArray[np.float64],
                 segment_times_s: NDArray[np.float64]) -> PiecewisePolynomial:
        """Construct from a solver's own output without re-validating (the hot path)."""
        poly = object.__new__(cls)
        breakpoints = np.empty(segment_times_s.size + 1)
        breakpoints[0] = 0.0
        np.cumsum(segment_times_s, out=breakpoints[1:])
        coefficients = np.array(coefficients)
        times = np.array(segment_times_s)
        for array in (coefficients, times, breakpoints):
            array.setflags(write=False)
        object.__setattr__(poly, 'coefficients', coefficients)
        object.__setattr__(poly, 'segment_times_s', times)
        object.__setattr__(poly, 'breakpoints_s', breakpoints)
        return poly

    @property
    def segment_count(self) -> int:
        return int(self.coefficients.shape[0])

    @property
    def degree(self) -> int:
        return int(self.coefficients.shape[1]) - 1

    @property
    def dimension(self) -> int:
        return int(self.coefficients.shape[2])

    @property
    def duration_s(self) -> float:
        return float(self.breakpoints_s[-1])

    def segment_index(self, t_s: ArrayLike) -> NDArray[np.intp]:
        """Index of the segment holding each time [T]; the last segment holds ``duration_s``."""
        t = np.asarray(t_s, dtype=np.float64)
        index = np.searchsorted(self.breakpoints_s, t, side='right') - 1
        return np.clip(index, 0, self.segment_count - 1)

    def evaluate(self, t_s: ArrayLike, derivative: int = 0) -> NDArray[np.float64]:
        """Values (or the ``derivative``-th time derivative) at times ``t_s [T]``: [T, D].

        Times outside ``[0, duration_s]`` extrapolate the first or last segment polynomial.

        Raises:
            ConfigError: If ``derivative`` is negative or a time is not finite.
        """
        if derivative < 0:
            msg = f'derivative={derivative!r} is invalid: must be >= 0'
            raise ConfigError(msg)
        t = np.asarray(t_s, dtype=np.float64)
        scalar = t.ndim == 0
        t = t.reshape(-1)
        if not np.all(np.isfinite(t)):
            msg = 't_s contains NaN or infinite times'
            raise ConfigError(msg)
        n = self.degree
        if derivative > n:
            values = np.zeros((t.size, self.dimension))
            return values[0] if scalar else values
        index = self.segment_index(t)
        duration = self.segment_times_s[index]  # [T] s
        tau = (t - self.breakpoints_s[index]) / duration  # [T]
        acc = evaluate_gathered(self.coefficients, index, tau, duration, derivative)
        return acc[0] if scalar else acc

    def sample(self, rate_hz: float, derivative: int = 0, *, start_s: float = 0.0
               ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Evaluate at ``start_s + k / rate_hz`` up to ``duration_s``: (t_s [T], values [T, D]).

        Raises:
            ConfigError: If ``rate_hz`` is not a positive finite number.
        """
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            msg = f'rate_hz={rate_hz!r} is invalid: must be finite and > 0'
            raise ConfigError(msg)
        count = math.floor((self.duration_s - start_s) * rate_hz + 1e-9) + 1
        t = start_s + np.arange(max(count, 0)) / rate_hz
        return t, self.evaluate(t, derivative)

    def at_vertices(self, derivative: int = 0) -> tuple[NDArray[np.float64],
                                                        NDArray[np.float64]]:
        """Derivative at every vertex from both sides: (left [S+1, D], right [S+1, D]).

        ``left[v]`` is the end of segment v-1 and ``right[v]`` the start of segment v (NaN where
        no such segment exists), so ``left - right`` is the jump at each vertex.
        """
        n = self.degree
        scale = self.segment_times_s[:, None] ** -float(derivative)  # [S, 1]
        if derivative > n:
            start = end = np.zeros((self.segment_count, self.dimension))
        else:
            f = derivative_factors(n, derivative)
            start = self.coefficients[:, derivative, :] * f[derivative] * scale
            end = np.einsum('j,sjd->sd', f, self.coefficients) * scale
        nan = np.full((1, self.dimension), np.nan)
        return np.vstack((nan, end)), np.vstack((start, nan))

    def derivative_cost(self, order: int) -> float:
        """``integral_0^duration |d^order p / dt^order|^2 dt``, exact (summed over D)."""
        Q = unit_cost_matrix(self.degree, order)
        per_segment = np.einsum('sid,ij,sjd->s', self.coefficients, Q, self.coefficients)
        return float(np.sum(per_segment * self.segment_times_s ** (1.0 - 2.0 * order)))

    def scaled_in_time(self, factor: float) -> PiecewisePolynomial:
        """The same path flown ``factor`` times slower: every segment time times ``factor``.

        Exact in this storage: the tau-coefficients stay, so velocity scales by 1/factor and
        acceleration by 1/factor^2 (and a min-derivative optimum stays optimal).
        """
        if not (math.isfinite(factor) and factor > 0):
            msg = f'time scale factor={factor!r} is invalid: must be finite and > 0'
            raise ConfigError(msg)
        return PiecewisePolynomial(self.coefficients, self.segment_times_s * factor)
