"""The bookkeeping of :class:`~uav_predict.self_scoring.recalibration.Recalibration`'s calls
applied in batches: the kept calls and marks, the region tests the calls pick, the rounds in
which they run, and the state each mark reads.

A region test reads the spread factor of its own calibration group (camera * N + step) as
the earlier tests of that group left it, and nothing else that the tests change; so a batch
of calls runs its tests in rounds, round ``r`` holding every group's tests of the ``r``-th
call that tests it (the tests of one call and group together, as one call did them), and
the results are those of one call at a time.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import NamedTuple

import numpy as np


class Pending(NamedTuple):
    """The arguments of one :meth:`Recalibration.score` call, kept until it is applied."""

    truth: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    weight: np.ndarray
    filter_index: int
    k: np.ndarray
    cam: np.ndarray
    budget: np.ndarray


class Mark(NamedTuple):
    """A point among the kept calls at which :meth:`Recalibration.mark` was asked for the
    tables of cameras ``cams [B]``."""

    handle: int
    cams: np.ndarray


class Tested(NamedTuple):
    """The ``T`` steps a batch of calls tests against their regions, and the state each
    test reads but for the spread factor, as it was after its call's counts."""

    item: np.ndarray  # [T] index into the batch's steps
    call: np.ndarray  # [T] which of the calls with tests it is of (0, 1, ...)
    origin: np.ndarray  # [calls with tests] each one's index in the batch
    turn: np.ndarray  # [calls with tests] the turn of each one's draws (hdr_draws)
    tail: np.ndarray  # [T, 2] the tails' counts of its group
    quantile: np.ndarray  # [T] the model core's log quantile
    quantile_filter: np.ndarray  # [T] the filter's
    matured: np.ndarray  # [T] the group's matured count


class TestsFound:
    """Collects a batch's :class:`Tested`, call by call."""

    def __init__(self) -> None:
        self._origin: list[int] = []
        self._turn: list[int] = []
        self._items: list[np.ndarray] = []
        self._state: list[tuple[np.ndarray, ...]] = []

    def add(self, call: int, turn: int, items: np.ndarray, groups: np.ndarray,
            state: Sequence[np.ndarray]) -> None:
        """The tests of batch call ``call`` (draws of ``turn``): its steps ``items`` of
        ``groups``, reading ``state`` (the flat tails' counts, log quantiles of the core and
        the filter, matured counts) as it is now."""
        self._origin.append(call)
        self._turn.append(turn)
        self._items.append(items)
        self._state.append(tuple(array[groups] for array in state))

    def done(self) -> Tested:
        """What was collected."""
        sizes = [items.size for items in self._items]
        if not sizes:
            none = np.zeros(0, dtype=np.int64)
            return Tested(none, none, none, none, np.zeros((0, 2)), np.zeros(0), np.zeros(0),
                          none)
        if len(sizes) == 1:  # (one call's: as they are)
            return Tested(self._items[0], np.zeros(sizes[0], dtype=np.int64),
                          np.array(self._origin), np.array(self._turn), *self._state[0])
        return Tested(np.concatenate(self._items), np.repeat(np.arange(len(sizes)), sizes),
                      np.array(self._origin), np.array(self._turn),
                      *(np.concatenate(column) for column in zip(*self._state, strict=True)))


class Snapshots:
    """The state each mark of a batch reads: the experts' counts after the calls before it
    (:meth:`take`, while they are applied), the spread factor after their region tests
    (:meth:`read_spread`, between the rounds).

    Args:
        marks: ``(calls of the batch before it, mark)`` pairs.
        horizon: Steps ``N`` per camera.
    """

    def __init__(self, marks: Sequence[tuple[int, Mark]], horizon: int) -> None:
        self.horizon = horizon
        self._at: dict[int, list[Mark]] = {}
        for position, mark in marks:
            self._at.setdefault(position, []).append(mark)
        self._marks = [mark for _, mark in marks]
        groups = [mark.cams[:, None] * horizon + np.arange(horizon) for mark in self._marks]
        #: [P] every mark's groups (its cameras' steps), flat, and the calls before each
        self.groups = (np.concatenate([g.reshape(-1) for g in groups]) if groups
                       else np.zeros(0, dtype=np.int64))
        self.position = (np.concatenate([np.full(g.size, p) for g, (p, _)
                                         in zip(groups, marks, strict=True)])
                         if groups else np.zeros(0, dtype=np.int64))
        self._spread = np.zeros(self.groups.size)
        self._taken: dict[int, tuple[np.ndarray, ...]] = {}

    def take(self, position: int, state: Sequence[np.ndarray]) -> None:
        """Keep the flat ``state`` (as :meth:`TestsFound.add`) of the marks after
        ``position`` calls."""
        for mark in self._at.get(position, ()):
            groups = mark.cams[:, None] * self.horizon + np.arange(self.horizon)  # [B, N]
            self._taken[mark.handle] = tuple(array[groups] for array in state)

    def read_spread(self, reads: np.ndarray, spread: np.ndarray) -> None:
        """Read the flat spread factor ``spread`` at the groups ``reads`` (indices into
        :attr:`groups`)."""
        if reads.size:
            self._spread[reads] = spread[self.groups[reads]]

    def done(self) -> Iterator[tuple[int, tuple[np.ndarray, ...]]]:
        """``(handle, (tails' counts [B, N, 2], log quantiles of the core and the filter,
        matured counts, spread factor [B, N] each))`` of every mark."""
        start = 0
        for mark in self._marks:
            size = mark.cams.size * self.horizon
            spread = self._spread[start:start + size].reshape(mark.cams.size, self.horizon)
            start += size
            yield mark.handle, (*self._taken[mark.handle], spread)


def tests_in_rounds(group: np.ndarray, call: np.ndarray, origin: np.ndarray,
                    snapshots: Snapshots) -> Iterator[tuple[np.ndarray | None, np.ndarray]]:
    """``(tests, reads)`` per round of the region tests of ``group`` (camera * N + step) and
    ``call`` (``[T]`` each, in call order; ``origin``: each call's index in the batch), the
    tests (``None`` after the last round) to run after reading the marks' spread factors at
    ``reads`` (indices into :attr:`Snapshots.groups`): those whose group has as many tested
    calls before the mark as rounds ran."""
    T = group.size
    if origin.size <= 1:  # one call with tests (a live frame's): one round
        tested = np.zeros(snapshots.groups.size, dtype=bool)
        if T and tested.size:
            tested = np.isin(snapshots.groups, group) & (snapshots.position > origin[0])
        yield (np.arange(T) if T else None), np.flatnonzero(~tested)
        if T:
            yield None, np.flatnonzero(tested)
        return
    round_of = np.zeros(T, dtype=np.int64)
    if T:
        order = np.lexsort((call, group))
        g, c = group[order], call[order]
        new_group = np.ones(T, dtype=bool)
        new_group[1:] = g[1:] != g[:-1]
        new_call = new_group.copy()
        new_call[1:] |= c[1:] != c[:-1]
        rank = np.cumsum(new_call)
        first = np.maximum.accumulate(np.where(new_group, np.arange(T), 0))
        round_of[order] = rank - rank[first]
    rounds = int(round_of.max()) + 1 if T else 0
    # the tested calls before each mark of its groups: the rounds to run before it reads
    span = int(max(origin.max(initial=0), snapshots.position.max(initial=0))) + 1
    codes = np.unique(group * span + origin[call])
    base = snapshots.groups * span
    need = (np.searchsorted(codes, base + snapshots.position)
            - np.searchsorted(codes, base))
    tests = np.argsort(round_of, kind='stable')
    test_bounds = np.searchsorted(round_of[tests], np.arange(rounds + 1))
    reads = np.argsort(need, kind='stable')
    read_bounds = np.searchsorted(need[reads], np.arange(rounds + 2))
    for r in range(rounds + 1):
        yield (tests[test_bounds[r]:test_bounds[r + 1]] if r < rounds else None,
               reads[read_bounds[r]:read_bounds[r + 1]])
