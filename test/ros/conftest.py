"""Loopback-only DDS fixtures for every ROS test.

``dds_env`` (session, autouse for tests under test/ros) sets ``ROS_AUTOMATIC_DISCOVERY_RANGE``,
the loopback Fast DDS profile and a random ``ROS_DOMAIN_ID`` in ``os.environ`` before any
rclpy context starts; subprocesses get the same variables from ``dds_env`` (a dict). Import
the ROS modules inside tests or fixtures, never at collection time before this runs.

``ros_context`` gives a fresh rclpy Context per test, an executor spinning in a thread, and
shuts both down afterwards. ``wait_for`` polls a condition with a deadline (a functional
timeout, not a timing assertion).
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from uav_common.dds_env import (
    apply_loopback_dds_env,
    domain_id_range,
    loopback_dds_env,
    random_domain_id,
)

NON_LOOPBACK_PREFIXES = ('lo',)


@pytest.fixture(scope='session', autouse=True)
def dds_env() -> Iterator[dict[str, str]]:
    """The loopback DDS environment (applied to ``os.environ`` for the whole session)."""
    saved = dict(os.environ)
    env = apply_loopback_dds_env()
    yield loopback_dds_env(int(env['ROS_DOMAIN_ID']))
    os.environ.clear()
    os.environ.update(saved)


def wait_for(condition: Callable[[], bool], timeout_s: float = 10.0,
             interval_s: float = 0.01) -> bool:
    """Poll ``condition`` until it holds or ``timeout_s`` passes; return its last value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(interval_s)
    return bool(condition())


def first_answered(send: Callable[[int], None], answered: Callable[[int], bool],
                   attempts: int = 30, wait_s: float = 1.0) -> int:
    """Send frames 1, 2, ... (``send(frame)``) until one is ``answered(frame)`` within
    ``wait_s``; the frame that was. A node in another process can be matched as seen from the
    sender's side before its reader has matched the sender's writer, and a volatile reader
    never gets what was sent before it matched: the first messages after discovery can be
    lost, so a test that counts answers first proves the path live with this."""
    for frame in range(1, attempts + 1):
        send(frame)
        if wait_for(lambda f=frame: answered(f), timeout_s=wait_s):
            return frame
    raise AssertionError(f'none of {attempts} frames was answered')


@dataclass
class RosHarness:
    """A private rclpy context with an executor spinning in a background thread."""

    context: Any
    executor: Any
    thread: threading.Thread
    nodes: list[Any] = field(default_factory=list)

    def add(self, node: Any) -> Any:
        """Spin ``node`` in this harness (destroyed at teardown)."""
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def node(self, name: str) -> Any:
        """A plain helper node in this context."""
        import rclpy

        return self.add(rclpy.create_node(name, context=self.context))


@contextmanager
def _harness(domain_id: int) -> Iterator[RosHarness]:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    executor = SingleThreadedExecutor(context=context)
    thread = threading.Thread(target=executor.spin, daemon=True)
    harness = RosHarness(context, executor, thread)
    thread.start()
    try:
        yield harness
    finally:
        executor.shutdown(timeout_sec=5.0)
        thread.join(timeout=5.0)
        for node in harness.nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=context)


@pytest.fixture
def ros_context(dds_env: dict[str, str]) -> Iterator[RosHarness]:
    """A fresh rclpy Context + spinning executor; everything is shut down afterwards."""
    with _harness(int(dds_env['ROS_DOMAIN_ID'])) as harness:
        yield harness


#: Private domains handed out in this pytest session (this process: one xdist worker, or the run).
_USED_DOMAINS: set[int] = set()


def fresh_domain_id(session: int) -> int:
    """A random domain other than ``session`` and, while there are any, than those handed out
    before in this session (where a killed node of an earlier test may linger)."""
    low, high = domain_id_range()
    free = set(range(low, high + 1)) - _USED_DOMAINS - {session}
    if not free:
        _USED_DOMAINS.clear()
    while (domain := random_domain_id()) == session or (free and domain not in free):
        pass
    _USED_DOMAINS.add(domain)
    return domain


@dataclass
class PrivateGraph:
    """A loopback domain of one test's own: ``env`` for its subprocesses, ``ros`` to watch it."""

    env: dict[str, str]
    ros: RosHarness


@pytest.fixture
def private_graph(dds_env: dict[str, str]) -> Iterator[PrivateGraph]:
    """A harness on a domain other than the session's, for tests that check the node graph.

    A node process that an earlier test killed stays in its domain's graph until its DDS lease
    runs out, so a check that no ``predictor`` is left would see that stale one on the
    session's domain.
    """
    domain = fresh_domain_id(int(dds_env['ROS_DOMAIN_ID']))
    with _harness(domain) as harness:
        yield PrivateGraph(loopback_dds_env(domain, dds_env), harness)


def non_loopback_tx_packets() -> int:
    """Packets sent so far by every network interface except loopback (from sysfs)."""
    total = 0
    root = '/sys/class/net'
    for name in os.listdir(root):
        if name.startswith(NON_LOOPBACK_PREFIXES):
            continue
        try:
            with open(f'{root}/{name}/statistics/tx_packets', encoding='ascii') as handle:
                total += int(handle.read())
        except OSError:
            continue
    return total


@pytest.fixture(scope='module')
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real (small, untrained, K = 1) LSTM-MDN checkpoint that needs 4 points."""
    import torch

    from uav_predict.checkpoint import save_checkpoint
    from uav_predict.model import MdnLstm, ModelConfig

    torch.manual_seed(0)
    folder = tmp_path_factory.mktemp('model')
    config = ModelConfig(observed=4, horizon=10, embedding_size=8, hidden_size=8, head_size=8,
                         components=1)
    save_checkpoint(folder / 'model.pt', MdnLstm(config))
    return folder


@pytest.fixture(name='wait_for')
def wait_for_fixture() -> Callable[..., bool]:
    """:func:`wait_for` for tests (test modules cannot import this conftest by name)."""
    return wait_for


@pytest.fixture(name='first_answered')
def first_answered_fixture() -> Callable[..., int]:
    """:func:`first_answered` for tests."""
    return first_answered


@pytest.fixture(name='non_loopback_tx_packets')
def non_loopback_tx_packets_fixture() -> Callable[[], int]:
    """:func:`non_loopback_tx_packets` for tests."""
    return non_loopback_tx_packets
