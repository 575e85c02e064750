"""Accounting of an online predictor's inputs: what arrived, what was dropped, and where.

Pure core (no ROS), used by the predictor node. Three kinds of drop are told apart, so that a
log or a diagnostics message can say how many observations were lost and by whom:

* ``upstream``: frames that never arrived. A camera stamps its frames at a steady rate, so a
  stamp that jumps by ``n`` periods on a key means ``n - 1`` frames were lost before the node
  (in the middleware or the sender). The period is the smallest positive stamp step among the
  key's last :data:`PERIOD_WINDOW` steps (robust to the gaps themselves); a key needs
  :data:`MIN_STEPS` steps before gaps are counted, and a jump longer than ``max_gap_s`` is a
  new track, not a loss.
* ``invalid``: messages that arrived but cannot be used (a malformed stamp).
* ``shed``: observations the node received but discarded because it was behind (its queue
  was full; the oldest are shed so that what is processed stays recent).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

#: Stamp steps per key that the period estimate looks back on.
PERIOD_WINDOW = 16
#: Stamp steps a key needs before its gaps are counted as lost frames.
MIN_STEPS = 3
#: A step counts as ``n`` periods when it is within this fraction of ``n`` periods.
_TOLERANCE = 0.25


@dataclass
class _KeyState:
    last_stamp_ns: int
    steps_ns: deque[int] = field(default_factory=lambda: deque(maxlen=PERIOD_WINDOW))
    rejected: int = 0  # invalid messages since the last valid one (already counted)


@dataclass
class InputMonitor:
    """Counts received, invalid, shed and upstream-lost observations per node.

    Args:
        max_gap_s: Stamp jumps longer than this start a new track and are not counted as
            loss (the tracker's ``max_gap_s``).
    """

    max_gap_s: float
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

    def arrived(self, key: str, stamp_ns: int) -> int:
        """Record an observation of ``key``; return the frames lost upstream just before it."""
        self.received += 1
        state = self._keys.get(key)
        if state is None:
            self._keys[key] = _KeyState(stamp_ns)
            return 0
        step = stamp_ns - state.last_stamp_ns
        state.last_stamp_ns = stamp_ns
        rejected, state.rejected = state.rejected, 0
        if step <= 0 or step > self.max_gap_s * 1e9:  # a new track: nothing to compare
            state.steps_ns.clear()
            return 0
        lost = 0
        if len(state.steps_ns) >= MIN_STEPS:
            period = min(state.steps_ns)
            periods = round(step / period)
            if periods >= 2 and abs(step - periods * period) <= _TOLERANCE * period:
                lost = max(0, periods - 1 - rejected)  # invalid frames are counted already
        state.steps_ns.append(step)
        self.upstream += lost
        return lost

    def forget(self, key: str) -> None:
        """Drop the state of ``key`` (its track was evicted)."""
        self._keys.pop(key, None)

    def summary(self) -> str:
        """One line for logs."""
        return (f'{self.received} observations received, {self.dropped} dropped '
                f'({self.upstream} lost upstream, {self.invalid} invalid, {self.shed} shed '
                'when behind)')
