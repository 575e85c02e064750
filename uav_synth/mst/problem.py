"""The minimum-derivative problem as data: vertex pattern, segment times, inequality constraints.

A problem is the fixed-derivative pattern of its vertices (:class:`_Pattern`), its segment
times and, optionally, :class:`Corridor` and :class:`DerivativeBounds` inequalities. A problem
the QP solver failed on is saved to a .npz file; :func:`load_problem` reads it back as keyword
arguments of :func:`uav_synth.mst.qp.solve_min_derivative`.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uav_common.configuration import require
from uav_common.errors import ConfigError
from uav_synth.mst.derivatives import Derivative, derivative_name
from uav_synth.mst.vertex import Vertex

UNDER_DETERMINED = ('the problem is under-determined: the cost does not fix every free '
                    'derivative (fix more boundary derivatives, e.g. velocity, or add waypoints)')

# ---------------------------------------------------------------------------------------------
# Inequality constraints


@dataclass(frozen=True)
class Corridor:
    """Keep segment ``segment`` (from vertex ``segment`` to ``segment + 1``) near its chord.

    Mellinger and Kumar 2011: every component of the offset from the straight line between
    the two vertex positions is at most ``half_width_m`` (an infinity-norm tube), enforced at
    ``samples`` evenly spaced interior points of the segment.
    """

    segment: int
    half_width_m: float
    samples: int = 10

    def __post_init__(self) -> None:
        require(isinstance(self.segment, int) and self.segment >= 0, 'corridor.segment',
                self.segment, 'an int >= 0')
        require(math.isfinite(self.half_width_m) and self.half_width_m > 0,
                'corridor.half_width_m', self.half_width_m, 'finite and > 0')
        require(isinstance(self.samples, int) and self.samples >= 1, 'corridor.samples',
                self.samples, 'an int >= 1')


@dataclass(frozen=True)
class DerivativeBounds:
    """Per-axis bounds ``|d^r p_d / dt^r| <= bound``, sampled at points of every segment.

    Attributes:
        velocity_mps: Bound on every velocity component, or None.
        acceleration_mps2: Bound on every acceleration component, or None.
        samples_per_segment: Sample points per segment, evenly spaced including both ends.
    """

    velocity_mps: float | None = None
    acceleration_mps2: float | None = None
    samples_per_segment: int = 12

    def __post_init__(self) -> None:
        for name in ('velocity_mps', 'acceleration_mps2'):
            value = getattr(self, name)
            require(value is None or (math.isfinite(value) and value > 0), f'bounds.{name}',
                    value, 'None or finite and > 0')
        require(isinstance(self.samples_per_segment, int) and self.samples_per_segment >= 2,
                'bounds.samples_per_segment', self.samples_per_segment, 'an int >= 2')

    def by_order(self) -> dict[int, float]:
        """``{derivative order: bound}`` for the bounds that are set."""
        found = {Derivative.VELOCITY: self.velocity_mps,
                 Derivative.ACCELERATION: self.acceleration_mps2}
        return {int(k): float(v) for k, v in found.items() if v is not None}


# ---------------------------------------------------------------------------------------------
# Problem description shared by the three methods


@dataclass(frozen=True, eq=False)
class _Pattern:
    """The vertices as arrays: which derivative is fixed where, and to what.

    Attributes:
        fixed: [M, R] bool, ``fixed[v, r]``: derivative r fixed at vertex v.
        values: [M, R, D] the fixed values (0 where free), SI units.
    """

    fixed: NDArray[np.bool_]
    values: NDArray[np.float64]

    @property
    def vertex_count(self) -> int:
        return int(self.fixed.shape[0])

    @property
    def dimension(self) -> int:
        return int(self.values.shape[2])


def _pattern_from_vertices(vertices: Sequence[Vertex], degree: int) -> _Pattern:
    orders = degree + 1
    for index, vertex in enumerate(vertices):
        for order in vertex.constraints:
            if order > degree:
                msg = (f'vertex {index} fixes {derivative_name(order)}, which a degree-{degree}'
                       ' polynomial cannot set independently (raise degree)')
                raise ConfigError(msg)
    fixed = np.zeros((len(vertices), orders), dtype=bool)
    values = np.zeros((len(vertices), orders, vertices[0].dimension))
    for index, vertex in enumerate(vertices):
        for order, value in vertex.constraints.items():
            fixed[index, order] = True
            values[index, order] = value
    return _Pattern(fixed, values)


def _check_segment_times(segment_times_s: ArrayLike, segments: int) -> NDArray[np.float64]:
    try:
        times = np.asarray(segment_times_s, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        msg = f'segment_times_s must be numeric: {exc}'
        raise ConfigError(msg) from exc
    if times.size != segments:
        msg = (f'segment_times_s has {times.size} entries, expected {segments} '
               f'(one per segment between {segments + 1} vertices)')
        raise ConfigError(msg)
    bad = ~(np.isfinite(times) & (times > 0))
    if bad.any():
        index = int(np.flatnonzero(bad)[0])
        msg = (f'segment_times_s[{index}]={float(times[index])!r} is invalid: every segment '
               'time must be finite and > 0')
        raise ConfigError(msg)
    return times


# ---------------------------------------------------------------------------------------------
# Failed problems, saved so that they can be reproduced


def _save_problem(pattern: _Pattern, times: NDArray[np.float64], degree: int, k: int,
                  continuity: int, corridors: Sequence[Corridor],
                  bounds: DerivativeBounds | None) -> Path:
    """Write a failed problem to a temporary .npz so it can be reproduced; its path."""
    fd, name = tempfile.mkstemp(prefix='uav_synth_qp_failure_', suffix='.npz')
    os.close(fd)
    corridor_rows = np.array([(c.segment, c.half_width_m, c.samples) for c in corridors],
                             dtype=np.float64).reshape(-1, 3)
    bound_values = (np.array([np.nan, np.nan, 0.0]) if bounds is None else np.array(
        [bounds.velocity_mps if bounds.velocity_mps is not None else np.nan,
         bounds.acceleration_mps2 if bounds.acceleration_mps2 is not None else np.nan,
         bounds.samples_per_segment], dtype=np.float64))
    with open(name, 'wb') as handle:
        np.savez(handle, fixed=pattern.fixed, values=pattern.values, segment_times_s=times,
                 degree=degree, cost_derivative=k, continuity=continuity,
                 corridors=corridor_rows, bounds=bound_values)
    return Path(name)


def load_problem(path: str | Path) -> dict[str, object]:
    """Keyword arguments of :func:`solve_min_derivative` from a file the QP path saved."""
    with np.load(path) as data:
        fixed, values = data['fixed'], data['values']
        vertices = [Vertex({int(r): values[v, r] for r in np.flatnonzero(fixed[v])})
                    for v in range(fixed.shape[0])]
        corridors = tuple(Corridor(int(c[0]), float(c[1]), int(c[2])) for c in data['corridors'])
        velocity, acceleration, samples = data['bounds']
        bounds = None if samples == 0 else DerivativeBounds(
            None if np.isnan(velocity) else float(velocity),
            None if np.isnan(acceleration) else float(acceleration), int(samples))
        return {'vertices': vertices, 'segment_times_s': data['segment_times_s'],
                'degree': int(data['degree']), 'cost_derivative': int(data['cost_derivative']),
                'continuity': int(data['continuity']), 'corridors': corridors,
                'bounds': bounds}
