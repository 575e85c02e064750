"""Named derivative orders of a trajectory, as in mav_trajectory_generation.

``Derivative.SNAP`` is the 4th time derivative of position; the integers are the orders, so a
``Derivative`` can index arrays and be compared with plain ints.
"""

from __future__ import annotations

from enum import IntEnum


class Derivative(IntEnum):
    """Derivative order with respect to time (0 = the value itself)."""

    POSITION = 0
    VELOCITY = 1
    ACCELERATION = 2
    JERK = 3
    SNAP = 4
    CRACKLE = 5
    POP = 6


def derivative_name(order: int) -> str:
    """A readable name for ``order`` (``'snap'``, or ``'derivative 9'`` past ``POP``)."""
    try:
        return Derivative(order).name.lower()
    except ValueError:
        return f'derivative {order}'
