"""InputMonitor: upstream losses from stamp gaps, exactly, on steady and irregular streams."""

from __future__ import annotations

import numpy as np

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
