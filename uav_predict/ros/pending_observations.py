"""The ``predictor`` node's queue of observations waiting for one model call.

Observations of the single-target topics that arrive together (one camera frame's worth, or
whatever a batch window collects) are predicted in one :meth:`Tracker.step` call. The queue is
bounded (``max_pending``): under overload the oldest observation is shed, and counted, rather
than letting the backlog and the latency grow. A batch is due when a frame's worth waits
(``flush_at``) or the oldest has waited the batch window; the node decides what triggers the
check (a guard condition, or the window timer).
"""

from __future__ import annotations

import time
from collections import deque

from uav_predict.tracker import Observation


class PendingObservations:
    """Observations not yet predicted, with their arrival times.

    Args:
        max_pending: Most observations kept; a new one beyond sheds the oldest.
        flush_at: Observations that make a batch due at once.
        window_s: Longest wait of the oldest observation before a batch is due (``inf``: none).
    """

    def __init__(self, max_pending: int, flush_at: int, window_s: float) -> None:
        self._observations: deque[Observation] = deque(maxlen=max_pending)
        self._arrivals: deque[float] = deque(maxlen=max_pending)  # perf_counter
        self.flush_at = flush_at
        self.window_s = window_s
        self._first_s = 0.0  # monotonic time the oldest pending observation came

    def __len__(self) -> int:
        return len(self._observations)

    def is_full(self) -> bool:
        """Whether the next :meth:`add` sheds the oldest observation."""
        return len(self._observations) == self._observations.maxlen

    def add(self, observation: Observation, arrival: float) -> None:
        """Queue ``observation``, which arrived at ``arrival`` (``time.perf_counter``)."""
        if not self._observations:
            self._first_s = time.monotonic()
        self._observations.append(observation)
        self._arrivals.append(arrival)

    def is_due(self) -> bool:
        """Whether a frame's worth waits, or the oldest has waited the batch window."""
        return (len(self._observations) >= self.flush_at
                or time.monotonic() - self._first_s >= self.window_s)

    def take(self) -> tuple[list[Observation], list[float]]:
        """Every pending observation and its arrival time, emptying the queue."""
        taken = list(self._observations), list(self._arrivals)
        self._observations.clear()
        self._arrivals.clear()
        return taken
