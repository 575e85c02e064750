"""Accounting of an online predictor's inputs: what arrived, what was dropped, and where.

Pure core (no ROS), used by the predictor node. Three kinds of drop are told apart:

* ``upstream``: frames that never arrived. A stamp that jumps by ``n`` periods on a key
  means ``n - 1`` frames were lost before the node. The period is the median of the lowest
  well-supported cluster of the key's last :data:`WINDOW` stamp steps (at least
  :data:`SUPPORT` of them, and :data:`MIN_STEPS` before any gap is counted), so a few short
  steps cannot shrink it and gaps do not widen it; the current period is kept while it holds
  that share of the steps, and an estimate that is an integer multiple of it keeps it too (a
  node that gets every ``n``-th frame for long). A
  jump over ``max_loss_gap_s``, a stamp going backwards, a repeated stamp and the step after
  a NaN observation are not losses.
* ``invalid``: messages that arrived but cannot be used (a malformed stamp).
* ``shed``: observations the node received but discarded because it was behind.

The keys are the node's input streams (one per topic), so the state is bounded by the topics
subscribed; a caller with ever-new keys calls :meth:`InputMonitor.forget`. How the counts are
reported: docs/ROS_INTERFACE.md ("Bad input and overload", "Diagnostics").
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, field

#: Stamp steps a key needs before its gaps are counted as lost frames.
MIN_STEPS = 3
#: Recent stamp steps per key that the period is estimated from.
WINDOW = 32
#: Share of the window the period's cluster must hold (fewer short steps are outliers).
SUPPORT = 0.25
#: A step counts as ``n`` periods when it is within this fraction of ``n`` periods.
_TOLERANCE = 0.25


#: Longest stamp jump counted as lost frames, seconds (longer: the stream paused).
MAX_LOSS_GAP_S = 5.0


@dataclass
class _KeyState:
    last_stamp_ns: int
    last_seen: bool
    period_ns: int = 0  # the estimate (0: none yet)
    rejected: int = 0  # invalid messages since the last valid one (already counted)
    recent: deque[int] = field(default_factory=lambda: deque(maxlen=WINDOW))  # arrival order
    ordered: list[int] = field(default_factory=list)  # the same steps, sorted

    def restart(self) -> None:
        """Forget the steps: the stream restarted or paused, its rate may have changed."""
        self.period_ns = 0
        self.recent.clear()
        self.ordered.clear()

    def add_step(self, step: int) -> None:
        """Take ``step`` into the window and re-estimate the period."""
        if len(self.recent) == WINDOW:
            oldest = self.recent[0]
            del self.ordered[bisect.bisect_left(self.ordered, oldest)]
        self.recent.append(step)
        bisect.insort(self.ordered, step)
        held = _supported_median(self.ordered, self.period_ns) if self.period_ns else 0
        if held:
            self.period_ns = held  # the period still holds its share: short steps are extras
            return
        estimate = _lowest_cluster_median(self.ordered)
        if estimate and self.period_ns and estimate > self.period_ns:
            multiple = round(estimate / self.period_ns)
            if multiple >= 2 and abs(estimate - multiple * self.period_ns) <= (
                    _TOLERANCE * self.period_ns):
                return  # only every n-th frame arrives of late: the period is unchanged
        self.period_ns = estimate


def _supported_median(ordered: list[int], period_ns: int) -> int:
    """The median of the sorted steps ``ordered`` within the tolerance of ``period_ns``, if they
    are enough to support it (see :func:`_lowest_cluster_median`), else 0."""
    need = max(MIN_STEPS, math.ceil(SUPPORT * len(ordered)))
    lo = bisect.bisect_left(ordered, period_ns * (1 - _TOLERANCE))
    hi = bisect.bisect_right(ordered, period_ns * (1 + _TOLERANCE))
    return ordered[(lo + hi) // 2] if hi - lo >= need else 0


def _lowest_cluster_median(ordered: list[int]) -> int:
    """The median of the lowest cluster of sorted steps ``ordered`` that is supported (see the
    module docstring), or 0 if there is none."""
    need = max(MIN_STEPS, math.ceil(SUPPORT * len(ordered)))
    for i in range(len(ordered) - need + 1):
        end = bisect.bisect_right(ordered, ordered[i] * (1 + 2 * _TOLERANCE), lo=i)
        if end - i >= need:
            return ordered[(i + end) // 2]
    return 0


@dataclass
class InputMonitor:
    """Counts received, invalid, shed and upstream-lost observations per node.

    Args:
        max_loss_gap_s: Stamp jumps longer than this are a paused stream, not lost frames.
    """

    max_loss_gap_s: float = MAX_LOSS_GAP_S
    received: int = 0
    invalid: int = 0
    shed: int = 0
    upstream: int = 0
    _keys: dict[str, _KeyState] = field(default_factory=dict)

    @property
    def dropped(self) -> int:
        """Every observation lost or discarded: upstream + invalid + shed."""
        return self.upstream + self.invalid + self.shed

    def rejected(self, key: str) -> None:
        """Record an invalid message of ``key`` (its frame is not lost upstream)."""
        self.invalid += 1
        state = self._keys.get(key)
        if state is not None:
            state.rejected += 1

    def arrived(self, key: str, stamp_ns: int, seen: bool = True) -> int:
        """Record an observation of ``key`` (``seen`` False: a NaN, target not seen); return
        the frames lost upstream just before it."""
        self.received += 1
        state = self._keys.get(key)
        if state is None:
            self._keys[key] = _KeyState(stamp_ns, seen)
            return 0
        step = stamp_ns - state.last_stamp_ns
        if step == 0:
            state.last_seen = seen
            return 0  # the same frame again: no step, nothing lost
        after_nan = not state.last_seen
        rejected, state.rejected = state.rejected, 0
        state.last_stamp_ns, state.last_seen = stamp_ns, seen
        if step < 0 or step > self.max_loss_gap_s * 1e9:
            state.restart()
            return 0
        if after_nan:
            return 0
        lost = 0
        period = state.period_ns
        if period:
            periods = round(step / period)
            if periods >= 2 and abs(step - periods * period) <= _TOLERANCE * period:
                lost = max(0, periods - 1 - rejected)  # invalid frames are counted already
        state.add_step(step)
        self.upstream += lost
        return lost

    def forget(self, key: str) -> None:
        """Drop the state of ``key`` (its track was evicted)."""
        self._keys.pop(key, None)

    def summary(self) -> str:
        """One line for logs."""
        return (f'{self.received} input messages received, {self.dropped} dropped '
                f'({self.upstream} lost upstream, {self.invalid} invalid, {self.shed} shed '
                f'when behind)')
