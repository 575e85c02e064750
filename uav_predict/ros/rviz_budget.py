"""Which predictions of the predictor node get RViz output (markers, path), and the time that
output may take. ROS-free: the node asks it before drawing and tells it what drawing cost.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from typing import TypeVar

T = TypeVar('T')


class RvizBudget:
    """Every ``rviz_every_n``-th prediction of an input topic is due for RViz output; a token
    bucket of RViz time fills at ``rviz_max_load`` seconds per second, holding at most
    ``burst_s`` seconds of accrual, and an output is made while it holds any and costs its
    time. Topics take turns: the one drawn longest ago goes first.

    Args:
        max_load: ``rviz_max_load`` at the start (the bucket starts full).
        burst_s: Wall time whose accrual the bucket holds.

    Attributes:
        published: RViz outputs (markers and/or path of one prediction) made so far.
        deferred: Outputs that were due but not made because of ``rviz_max_load`` (a topic
            counts once per batch).
    """

    def __init__(self, max_load: float, burst_s: float) -> None:
        self.burst_s = burst_s
        self.published = 0
        self.deferred = 0
        self._tokens = max_load * burst_s
        self._clock = time.perf_counter()
        self._due: dict[str, int] = {}  # prediction index of each topic's next output
        self._turn: dict[str, int] = {}  # when the topic last had output

    def add_topic(self, topic: str) -> None:
        """Start counting the predictions of ``topic`` (its first one is due)."""
        self._due[topic] = 0
        self._turn[topic] = -1

    def is_due(self, topic: str, index: int) -> bool:
        """True if prediction ``index`` of ``topic`` is due for output."""
        return index >= self._due[topic]

    def in_turn(self, indexed: Iterable[tuple[int, str, T]]) -> list[tuple[int, str, T]]:
        """The due ``(index, topic, item)`` entries, the topic drawn longest ago first
        (stable)."""
        due = [entry for entry in indexed if self.is_due(entry[1], entry[0])]
        due.sort(key=lambda entry: self._turn[entry[1]])
        return due

    def tokens_left(self, max_load: float) -> float | None:
        """The time now if the bucket (refilled first at ``max_load``) allows an output,
        else None."""
        now = time.perf_counter()
        self._tokens = min(max_load * self.burst_s,
                           self._tokens + max_load * (now - self._clock))
        self._clock = now
        return now if self._tokens > 0.0 else None

    def spent(self, topic: str, index: int, started: float, every_n: int) -> None:
        """Account an output of ``topic``'s prediction ``index`` begun at ``started``; its
        next output is due ``every_n`` predictions later."""
        self._tokens -= time.perf_counter() - started
        self._due[topic] = index + every_n
        self._turn[topic] = self.published
        self.published += 1
