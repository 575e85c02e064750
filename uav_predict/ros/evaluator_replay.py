"""The evaluator's replay loop: the bag's observations into the live predictor, paced.

Each recorded observation's CDR bytes are published unchanged, with the bag's camera infos
up to its log time before it. Pacing: ``rate: 0`` is flow control (at most ``max_in_flight``
observations due an answer; no answer for ``timeout_s`` with some due declares the predictor
stalled and stops the replay), ``rate: r`` the bag's own timing times ``r``. A trust violation
stops the replay at the next message. After the last one the answers still on their way are
awaited up to ``timeout_s``; what is then unanswered is counted missing.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from rclpy.executors import SingleThreadedExecutor

from uav_common.bag_reader import RawObservation
from uav_predict.bag_replay import window_end_stamps

if TYPE_CHECKING:
    from uav_predict.ros.evaluator_node import EvaluatorNode


def spin_until(executor: SingleThreadedExecutor, done: Callable[[], bool],
               timeout_s: float) -> bool:
    """Spin ``executor`` until ``done()``; False if ``timeout_s`` passed first."""
    deadline = time.monotonic() + timeout_s
    while not done():
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return False
        executor.spin_once(timeout_sec=min(0.05, remaining))
    return True


class _Replay:
    """The state of one replay: the stamps due an answer and the pacing clocks."""

    def __init__(self, node: EvaluatorNode, executor: SingleThreadedExecutor) -> None:
        self.node = node
        self.executor = executor
        self.config = node.config
        self.due: list[int] = []  # stamps published and still waiting for a prediction
        self.start_wall = time.monotonic()
        self.start_bag = node.bag.messages[0].log_time_ns
        self.last_progress = time.monotonic()
        self.stalled = False
        self._next_info = 0

    def wait_for_turn(self, index: int, message: RawObservation) -> bool:
        """Wait until ``message`` may be sent; False if the predictor stalled (logged)."""
        config = self.config
        if config.rate > 0:
            target = self.start_wall + (message.log_time_ns - self.start_bag) / 1e9 / config.rate
            while (wait := target - time.monotonic()) > 0:
                self.executor.spin_once(timeout_sec=min(0.05, wait))
            return True
        self._await_room()
        if self.stalled:
            self.node.get_logger().error(
                f'no prediction for {config.timeout_s:g} s with {len(self.due)} due: '
                f'predictor dead or stalled; stopping the replay at message '
                f'{index} of {len(self.node.bag.messages)}')
        return not self.stalled

    def _await_room(self) -> None:
        """Flow control: spin until fewer than ``max_in_flight`` answers are due, a trust
        violation, or no answer for ``timeout_s`` (then :attr:`stalled`)."""
        node, config = self.node, self.config
        while True:
            received = len(node.predictions)
            self.due = [t for t in self.due if t not in node.predictions]
            if len(self.due) < config.max_in_flight:
                return
            self.executor.spin_once(timeout_sec=0.05)
            node.trust.scan()
            if node.trust.violations:
                return
            if len(node.predictions) > received:
                self.last_progress = time.monotonic()
            elif time.monotonic() - self.last_progress > config.timeout_s:
                self.stalled = True
                return

    def send(self, message: RawObservation, answer_due: bool) -> None:
        """Publish the camera infos logged up to ``message``, then ``message``."""
        node, infos = self.node, self.node.bag.camera_infos
        while self._next_info < len(infos) and infos[self._next_info][0] <= message.log_time_ns:
            node.publish_camera_info(infos[self._next_info][1], infos[self._next_info][2])
            self._next_info += 1
        node.publish_raw(message.data, message.stamp_ns)
        if answer_due:
            if not self.due:
                self.last_progress = time.monotonic()
            self.due.append(message.stamp_ns)

    def drain(self) -> None:
        """Await the last predictions, which may still be on their way."""
        node = self.node
        if not self.stalled and not node.trust.violations:
            spin_until(self.executor, lambda: (all(t in node.predictions for t in self.due)
                                               or bool(node.trust.violations)),
                       self.config.timeout_s)
        node.trust.scan(force=True)


def replay(node: EvaluatorNode, executor: SingleThreadedExecutor) -> int:
    """Publish every observation, collecting predictions; returns the count left missing."""
    config = node.config
    log = node.get_logger()
    messages = node.bag.messages
    # a detection, or a window's last frame (whose detection may be missed: a coasting answer)
    ends = window_end_stamps(node.bag, config.window_config)
    finite = [m.answer_due or (m.valid_stamp and m.stamp_ns in ends) for m in messages]
    pace = 'flow control' if config.rate == 0 else f'{config.rate:g} x bag time'
    log.info(f'replaying {len(messages)} messages from {node.bag.path} on {node.topic} '
             f'({pace}{", detection clouds" if node.multi_target else ""}); predictions on '
             f'{node.prediction_topic}')
    from tqdm import tqdm

    bar = tqdm(total=len(messages), unit='obs', desc='replay', file=sys.stderr,
               disable=not (config.progress and sys.stderr.isatty()), leave=False)
    state = _Replay(node, executor)
    for index, message in enumerate(messages):
        if node.trust.violations:
            log.error(f'stopping the replay at message {index} of {len(messages)}: '
                      'untrusted evaluation')
            break
        if not state.wait_for_turn(index, message):
            break
        state.send(message, finite[index])
        bar.update(1)
        executor.spin_once(timeout_sec=0.0)
        node.trust.scan()
    bar.close()
    state.drain()
    return _count_missing(node, [m.stamp_ns for m, ok in zip(messages, finite, strict=True)
                                 if ok])


def _count_missing(node: EvaluatorNode, expected: list[int]) -> int:
    """Log the replay's outcome (and the answers ignored); the ``expected`` stamps missing."""
    log = node.get_logger()
    missing = sum(1 for t in expected if t not in node.predictions)
    log.info(f'replayed {node.bag.path}: {len(expected)} finite observations, '
             f'{len(node.predictions)} predictions received, {missing} missing')
    ignored = node.unsent + node.duplicates + node.rejected + node.unattributed
    node.replay_summary = node.ignored_summary()  # for metrics.md: as logged, at the end
    if ignored:
        log.warning(node.replay_summary)
    return missing
