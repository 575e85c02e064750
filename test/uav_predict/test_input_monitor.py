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
    monitor = InputMonitor(max_gap_s=1.0)
    lost = _feed(monitor, 'a', kept.tolist())
    assert lost == monitor.upstream == len(frames) - len(kept) - (frames[-1] - kept[-1])
    assert monitor.received == len(kept)
    assert monitor.dropped == monitor.upstream


def test_keys_are_independent_and_new_tracks_are_not_losses() -> None:
    monitor = InputMonitor(max_gap_s=0.25)
    _feed(monitor, 'a', [0, 1, 2, 3, 4, 6])  # one lost
    _feed(monitor, 'b', [0, 1, 2, 3, 4, 5])
    assert monitor.upstream == 1
    _feed(monitor, 'a', [100, 101, 102, 103])  # > max_gap_s: a new track
    _feed(monitor, 'a', [50, 51])  # backwards: a new track
    assert monitor.upstream == 1


def test_jittered_stamps_and_a_slower_rate_are_not_losses() -> None:
    rng = np.random.default_rng(1)
    stamps = np.cumsum(PERIOD_NS * (1 + rng.uniform(-0.1, 0.1, 200))).astype(np.int64)
    monitor = InputMonitor(max_gap_s=1.0)
    for stamp in stamps:
        monitor.arrived('a', int(stamp))
    assert monitor.upstream == 0
    slow = InputMonitor(max_gap_s=1.0)
    _feed(slow, 'a', list(range(0, 400, 3)))  # a steady 10 Hz stream
    assert slow.upstream == 0
    assert 'dropped' in slow.summary()


def test_an_invalid_message_is_not_also_counted_as_lost() -> None:
    monitor = InputMonitor(max_gap_s=1.0)
    _feed(monitor, 'a', [0, 1, 2, 3, 4])
    monitor.rejected('a')  # frame 5 arrived with a malformed stamp
    _feed(monitor, 'a', [6, 8])  # frame 7 was lost upstream
    assert (monitor.invalid, monitor.upstream, monitor.dropped) == (1, 1, 2)
