"""Accounting of an online predictor's inputs: what arrived, what was dropped, and where.

Pure core (no ROS), used by the predictor node. Three kinds of drop are told apart, so that a
log or a diagnostics message can say how many observations were lost and by whom:

* ``upstream``: frames that never arrived. A camera stamps its frames at a steady rate, so a
  stamp that jumps by ``n`` periods on a key means ``n - 1`` frames were lost before the node
  (in the middleware or the sender). The period is the smallest positive stamp step since
  the key's stream (re)started: robust to the gaps themselves, also when a node that falls
  behind receives only every n-th frame for a long time (a window of recent steps would then
  take n periods for one); a key needs :data:`MIN_STEPS` steps before gaps are counted. Not
  losses: a jump longer than ``max_loss_gap_s`` (the stream paused), a stamp that goes
  backwards (it restarted), and the step after a NaN observation (the sender said the target
  was gone; a pause may follow, as between the sequences of a bag).
* ``invalid``: messages that arrived but cannot be used (a malformed stamp).
* ``shed``: observations the node received but discarded because it was behind (its queue
  was full; the oldest are shed so that what is processed stays recent).

The keys are the node's input streams (one per topic, also for a multi-target topic, whose
frames are its stamps), so the per-key state is bounded by the topics subscribed; a caller
with ever-new keys calls :meth:`InputMonitor.forget`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

#: Stamp steps a key needs before its gaps are counted as lost frames.
MIN_STEPS = 3
#: A step counts as ``n`` periods when it is within this fraction of ``n`` periods.
_TOLERANCE = 0.25


#: Longest stamp jump counted as lost frames, seconds (longer: the stream paused).
MAX_LOSS_GAP_S = 5.0


@dataclass
class _KeyState:
    last_stamp_ns: int
    last_seen: bool
    steps: int = 0  # stamp steps since the stream (re)started
    period_ns: int = 0  # the smallest of them
    rejected: int = 0  # invalid messages since the last valid one (already counted)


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
        after_nan = not state.last_seen
        rejected, state.rejected = state.rejected, 0
        state.last_stamp_ns, state.last_seen = stamp_ns, seen
        if step <= 0 or step > self.max_loss_gap_s * 1e9:
            state.steps = 0  # restarted or paused: the period may have changed
            return 0
        lost = 0
        if state.steps >= MIN_STEPS and not after_nan:
            period = state.period_ns
            periods = round(step / period)
            if periods >= 2 and abs(step - periods * period) <= _TOLERANCE * period:
                lost = max(0, periods - 1 - rejected)  # invalid frames are counted already
        state.period_ns = step if state.steps == 0 else min(state.period_ns, step)
        state.steps += 1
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
