"""Message helpers both packages' conversions share: the conversion error, stamps and headers.

A stamp is integer nanoseconds since the epoch in the cores and ``builtin_interfaces/Time`` on
the wire. :func:`stamp_to_ns` reads any stamp (for bookkeeping by stamp, e.g. matching an
answer to what was sent); :func:`valid_stamp_ns` is the check for an input stamp that outputs
are stamped from: it refuses a stamp before the epoch or with ``nanosec`` of a second or more,
which no output could carry on unchanged. :func:`ns_to_stamp` refuses what
``builtin_interfaces/Time`` cannot hold.
"""

from __future__ import annotations

from builtin_interfaces.msg import Time
from std_msgs.msg import Header

from uav_common.errors import UavTrajError

_NS_PER_S = 1_000_000_000


class MessageError(UavTrajError, ValueError):
    """A message that cannot be converted: its content does not follow the documented layout
    (wrong model, sizes, fields, non-finite values or an unusable stamp)."""


def stamp_to_ns(stamp: Time) -> int:
    """``builtin_interfaces/Time`` as integer nanoseconds (any stamp, unchecked)."""
    return int(stamp.sec) * _NS_PER_S + int(stamp.nanosec)


def valid_stamp_ns(stamp: Time) -> int:
    """A received stamp as integer nanoseconds, if the outputs can carry it on unchanged.

    Raises:
        MessageError: For a stamp before the epoch (``sec < 0``) or with ``nanosec`` of a
            second or more (not normalised): no output could be stamped from it.
    """
    sec, nanosec = int(stamp.sec), int(stamp.nanosec)
    if sec < 0 or not 0 <= nanosec < _NS_PER_S:
        msg = (f'stamp sec={sec}, nanosec={nanosec} is not a normalised time after the epoch '
               f'(0 <= sec < 2^31, 0 <= nanosec < 10^9)')
        raise MessageError(msg)
    return sec * _NS_PER_S + nanosec


def ns_to_stamp(stamp_ns: int) -> Time:
    """Integer nanoseconds (>= 0) as ``builtin_interfaces/Time``.

    Raises:
        MessageError: For a negative or out-of-range time.
    """
    stamp_ns = int(stamp_ns)
    sec, nanosec = divmod(stamp_ns, _NS_PER_S)
    if not 0 <= sec < 2**31:
        msg = f'stamp {stamp_ns} ns is outside builtin_interfaces/Time (0 .. 2^31 s)'
        raise MessageError(msg)
    return Time(sec=sec, nanosec=nanosec)


def header(stamp_ns: int, frame_id: str) -> Header:
    """A header stamped ``stamp_ns`` in ``frame_id``.

    Raises:
        MessageError: For a stamp ``builtin_interfaces/Time`` cannot hold.
    """
    out = Header()
    out.stamp = ns_to_stamp(stamp_ns)
    out.frame_id = frame_id
    return out
