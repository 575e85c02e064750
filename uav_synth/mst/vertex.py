"""Vertices: the support points of a piecewise polynomial and their derivative constraints.

Vocabulary (as in mav_trajectory_generation): a *vertex* describes the properties of a support
point of a polynomial path; pairs of consecutive vertices form *segments*. A vertex fixes any
subset of derivative orders to given values (``{order: value [D]}``); every order it does not
fix is free, i.e. left to the optimiser (and made continuous at inner vertices up to the
continuity order of the problem).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uav_common.errors import ConfigError
from uav_synth.mst.derivatives import Derivative, derivative_name


def _as_vector(value: ArrayLike, what: str) -> NDArray[np.float64]:
    array = np.atleast_1d(np.asarray(value, dtype=np.float64))
    if array.ndim != 1 or array.size == 0:
        msg = f'{what} must be a non-empty 1-D vector, got shape {array.shape}'
        raise ConfigError(msg)
    if not np.all(np.isfinite(array)):
        msg = f'{what}={array.tolist()!r} is invalid: must be finite'
        raise ConfigError(msg)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class Vertex:
    """A support point: the fixed derivatives of the trajectory at one instant.

    Attributes:
        constraints: ``{derivative order: value [D]}`` in SI units of that derivative
            (m, m/s, m/s^2, ... for positions; rad, rad/s, ... for yaw). Orders not present
            are free.
        dimension: D, the number of components of every value.
    """

    constraints: Mapping[int, NDArray[np.float64]]
    dimension: int = field(init=False)

    def __init__(self, constraints: Mapping[int, ArrayLike]) -> None:
        checked: dict[int, NDArray[np.float64]] = {}
        dimension = None
        for order, value in sorted(constraints.items()):
            if isinstance(order, bool) or not isinstance(order, int | np.integer) or order < 0:
                msg = f'vertex constraint order {order!r} is invalid: must be an int >= 0'
                raise ConfigError(msg)
            vector = _as_vector(value, f'vertex {derivative_name(int(order))}')
            if dimension is None:
                dimension = vector.size
            elif vector.size != dimension:
                msg = (f'vertex {derivative_name(int(order))} has {vector.size} components, '
                       f'but other constraints of the same vertex have {dimension}')
                raise ConfigError(msg)
            checked[int(order)] = vector
        if dimension is None:
            msg = 'a vertex needs at least one constraint (use Vertex.free(dimension))'
            raise ConfigError(msg)
        object.__setattr__(self, 'constraints', MappingProxyType(checked))
        object.__setattr__(self, 'dimension', dimension)

    @classmethod
    def fixed(cls, position: ArrayLike, *, rest: bool = False,
              rest_up_to: int = Derivative.JERK) -> Vertex:
        """A vertex with fixed position; with ``rest``, derivatives 1..``rest_up_to`` are zero.

        ``rest_up_to`` defaults to JERK, the boundary condition of a minimum-snap trajectory
        that starts or ends hovering (k_r - 1 = 3 derivatives); use ``Derivative.VELOCITY``
        for a minimum-acceleration (yaw) problem.
        """
        position = _as_vector(position, 'vertex position')
        constraints: dict[int, ArrayLike] = {Derivative.POSITION: position}
        if rest:
            for order in range(1, int(rest_up_to) + 1):
                constraints[order] = np.zeros_like(position)
        return cls(constraints)

    @classmethod
    def free(cls, dimension: int, *, position: ArrayLike | None = None) -> Vertex:
        """A vertex that fixes nothing but (optionally) its position.

        Without a position the vertex only marks a segment boundary; it still needs a
        dimension, so the constraint set is empty and D is given explicitly.
        """
        if position is not None:
            return cls({Derivative.POSITION: position})
        if dimension < 1:
            msg = f'dimension={dimension!r} is invalid: must be >= 1'
            raise ConfigError(msg)
        vertex = object.__new__(cls)
        object.__setattr__(vertex, 'constraints', MappingProxyType({}))
        object.__setattr__(vertex, 'dimension', int(dimension))
        return vertex

    @classmethod
    def moving(cls, position: ArrayLike, velocity: ArrayLike,
               **higher: ArrayLike) -> Vertex:
        """A vertex with fixed position and velocity (``acceleration=...`` etc. optional)."""
        constraints: dict[int, ArrayLike] = {Derivative.POSITION: position,
                                             Derivative.VELOCITY: velocity}
        for name, value in higher.items():
            try:
                constraints[Derivative[name.upper()]] = value
            except KeyError:
                known = [d.name.lower() for d in Derivative]
                msg = f'unknown derivative name {name!r} (known: {known})'
                raise ConfigError(msg) from None
        return cls(constraints)

    def with_constraint(self, order: int, value: ArrayLike) -> Vertex:
        """A copy of this vertex that also fixes derivative ``order`` to ``value``."""
        constraints: dict[int, ArrayLike] = dict(self.constraints)
        constraints[int(order)] = value
        return Vertex(constraints)

    def is_fixed(self, order: int) -> bool:
        return order in self.constraints

    def __repr__(self) -> str:
        parts = ', '.join(f'{derivative_name(k)}={v.tolist()}'
                          for k, v in self.constraints.items())
        return f'Vertex({parts or f"free, D={self.dimension}"})'


def vertices_from_waypoints(waypoints: ArrayLike, *, rest_up_to: int = Derivative.JERK
                            ) -> list[Vertex]:
    """Vertices through ``waypoints [M, D]``, at rest at the first and last one."""
    points = np.asarray(waypoints, dtype=np.float64)
    if points.ndim != 2 or points.shape[0] < 2:
        msg = f'waypoints must have shape [M >= 2, D], got {points.shape}'
        raise ConfigError(msg)
    last = points.shape[0] - 1
    return [Vertex.fixed(p, rest=i in (0, last), rest_up_to=rest_up_to)
            for i, p in enumerate(points)]


def check_vertices(vertices: Iterable[Vertex]) -> list[Vertex]:
    """The vertices as a list, after checking there are >= 2 and they agree on D."""
    vertices = list(vertices)
    if len(vertices) < 2:
        msg = f'a trajectory needs at least 2 vertices, got {len(vertices)}'
        raise ConfigError(msg)
    for index, vertex in enumerate(vertices):
        if not isinstance(vertex, Vertex):
            msg = f'vertex {index} is a {type(vertex).__name__}, not a Vertex'
            raise ConfigError(msg)
        if vertex.dimension != vertices[0].dimension:
            msg = (f'vertex {index} has dimension {vertex.dimension}, '
                   f'vertex 0 has {vertices[0].dimension}')
            raise ConfigError(msg)
    return vertices
