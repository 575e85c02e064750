"""InputMonitor: upstream losses from stamp gaps, exactly, on steady and irregular streams."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from uav_predict.input_monitor import MIN_STEPS, InputMonitor

PERIOD_NS = 33_333_333


def _feed(monitor: InputMonitor, key: str, frames: list[int]) -> int:
    return sum(monitor.arrived(key, f * PERIOD_NS) for f in frames)


def test_every_dropped_frame_of_a_steady_stream_is_counted() -> None:
    rng = np.random.default_rng(0)
    frames = np.arange(1000)
    kept = frames[np.concatenate([np.ones(MIN_STEPS + 1, bool),
                                  rng.random(len(frames) - MIN_STEPS - 1) > 0.3])]
    monitor = InputMonitor()
    lost = _feed(monitor, 'a', kept.tolist())
    assert lost == monitor.upstream == len(frames) - len(kept) - (frames[-1] - kept[-1])
    assert monitor.received == len(kept)
    assert monitor.dropped == monitor.upstream


def test_keys_are_independent_and_pauses_and_restarts_are_not_losses() -> None:
    monitor = InputMonitor(max_loss_gap_s=1.0)
    _feed(monitor, 'a', [0, 1, 2, 3, 4, 6])  # one lost
    _feed(monitor, 'b', [0, 1, 2, 3, 4, 5])
    assert monitor.upstream == 1
    _feed(monitor, 'a', [100, 101, 102, 103])  # > max_loss_gap_s: the stream paused
    _feed(monitor, 'a', [50, 51])  # backwards: it restarted
    assert monitor.upstream == 1
    _feed(monitor, 'b', [6, 7, 8])
    monitor.arrived('b', 9 * PERIOD_NS, seen=False)  # the sender says: target gone
    _feed(monitor, 'b', [20, 21, 22])  # then a pause (as between the sequences of a bag)
    assert monitor.upstream == 1
    _feed(monitor, 'b', [24])  # a loss again once it runs steadily
    assert monitor.upstream == 2


def test_jittered_stamps_and_a_slower_rate_are_not_losses() -> None:
    rng = np.random.default_rng(1)
    stamps = np.cumsum(PERIOD_NS * (1 + rng.uniform(-0.1, 0.1, 200))).astype(np.int64)
    monitor = InputMonitor()
    for stamp in stamps:
        monitor.arrived('a', int(stamp))
    assert monitor.upstream == 0
    slow = InputMonitor()
    _feed(slow, 'a', list(range(0, 400, 3)))  # a steady 10 Hz stream
    assert slow.upstream == 0
    assert 'dropped' in slow.summary()


def test_an_invalid_message_is_not_also_counted_as_lost() -> None:
    monitor = InputMonitor()
    _feed(monitor, 'a', [0, 1, 2, 3, 4])
    monitor.rejected('a')  # frame 5 arrived with a malformed stamp
    _feed(monitor, 'a', [6, 8])  # frame 7 was lost upstream
    assert (monitor.invalid, monitor.upstream, monitor.dropped) == (1, 1, 2)


def test_the_summary_names_every_kind_of_drop() -> None:
    monitor = InputMonitor()
    _feed(monitor, 'a', [0, 1, 2, 3, 4])
    monitor.rejected('a')
    _feed(monitor, 'a', [6, 8])
    monitor.shed += 2
    assert monitor.summary() == ('7 input messages received, 4 dropped (1 lost upstream, '
                                 '1 invalid, 2 shed when behind)')


PERIOD_25HZ_NS = 40_000_000


def test_one_extra_frame_does_not_shrink_the_period():
    """A 25 Hz stream with one extra frame 1 ms after frame 10: nothing was lost; a loss
    afterwards still counts once."""
    stamps = [f * PERIOD_25HZ_NS for f in range(40)]
    stamps.insert(11, 10 * PERIOD_25HZ_NS + 1_000_000)
    monitor = InputMonitor()
    assert sum(monitor.arrived('a', s) for s in stamps) == 0
    assert monitor.arrived('a', 41 * PERIOD_25HZ_NS) == 1  # frame 40 was lost


def test_a_node_that_gets_every_third_frame_for_long_counts_every_loss():
    monitor = InputMonitor()
    _feed(monitor, 'a', list(range(10)))
    _feed(monitor, 'a', list(range(12, 600, 3)))  # 2 of every 3 frames lost, for long
    assert monitor.upstream == 2 * len(range(12, 600, 3))


@st.composite
def streams(draw, *, extras: bool):
    """``(stamps, lost)``: a steady stream of period P with jitter, repeated stamps, runs of
    lost frames (``lost`` of them, after a clean start) and, if ``extras``, now and then an
    extra frame anywhere between two frames (a short step)."""
    period = draw(st.integers(5_000_000, 100_000_000))
    jitter = draw(st.floats(0.0, 0.01 if not extras else 0.05))
    count = draw(st.integers(10, 300))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    gaps = rng.choice(6, size=count, p=[0.6, 0.2, 0.1, 0.05, 0.03, 0.02])
    gaps[:8] = 0  # a clean start: the period is known before the first loss
    frames = np.cumsum(gaps + 1)
    stamps = (frames * period + rng.uniform(-jitter, jitter, count) * period).astype(np.int64)
    out = []
    repeat = draw(st.floats(0.0, 0.3))
    extra = draw(st.floats(0.0, 0.1)) if extras else 0.0
    for k, stamp in enumerate(stamps.tolist()):
        out.append(stamp)
        if rng.random() < repeat:
            out.append(stamp)
        if k + 1 < count and k >= 8 and rng.random() < extra:
            # an extra frame somewhere before the next one, once the clean start has shown
            # the period (before it, a stream of extras is a faster stream)
            out.append(stamp + int(rng.uniform(0.001, 0.999) * (stamps[k + 1] - stamp)))
    return out, int(gaps.sum())


@settings(max_examples=300, deadline=None)
@given(streams(extras=False))
def test_jittered_repeated_stamps_count_exactly_the_lost_frames(stream):
    stamps, lost = stream
    monitor = InputMonitor()
    assert sum(monitor.arrived('a', s) for s in stamps) == lost == monitor.upstream


@settings(max_examples=300, deadline=None)
@given(streams(extras=True))
def test_short_steps_never_invent_losses(stream):
    stamps, lost = stream
    monitor = InputMonitor()
    for stamp in stamps:
        monitor.arrived('a', stamp)
    assert monitor.upstream <= lost
