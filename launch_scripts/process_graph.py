"""The running processes of one node graph, and how they are stopped.

:func:`run_graph` starts one process per node in its own session (a terminal Ctrl-C reaches
only the launcher), waits until a node exits or a stop signal (SIGINT, SIGTERM) arrives, then
gives every node SIGINT, and SIGTERM and SIGKILL after grace periods. A stop signal that
arrives while a node is being started is held until the process is recorded, so no node runs
that :meth:`Graph.stop` does not know. How the argv of each node is found:
:mod:`launch_scripts.launcher`.
"""

from __future__ import annotations

import logging
import signal
import subprocess
import time
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the launcher imports this module to run its graphs
    from launch_scripts.launcher import NodeSpec

LOG = logging.getLogger(__name__)


class Graph:
    """Running processes of one graph (see the module docstring for how they stop)."""

    def __init__(self) -> None:
        self.specs: list[NodeSpec] = []
        self.processes: list[subprocess.Popen[bytes]] = []

    def start(self, specs: Sequence[NodeSpec], argvs: Sequence[list[str]],
              env: Mapping[str, str]) -> None:
        """Start one process per node, in order.

        A stop signal that arrives meanwhile is held (see :func:`_raise_stop`) until the
        process being started is recorded, then raised: raised inside ``Popen`` after the
        fork, it would leave a node running that :meth:`stop` does not know.
        """
        _STOP.hold = True
        try:
            for spec, argv in zip(specs, argvs, strict=True):
                if _STOP.pending:
                    break
                pids = {s.name: p.pid for s, p in zip(self.specs, self.processes, strict=True)}
                argv = [*argv, *(word for parameter, name in spec.pid_parameters
                                 if name in pids
                                 for word in ('-p', f'{parameter}:={pids[name]}'))]
                LOG.info('starting %s: %s', spec.name, ' '.join(argv))
                # own session: a terminal Ctrl-C reaches only the launcher, which then stops
                # the nodes in order instead of racing them
                self.processes.append(subprocess.Popen(argv, env=dict(env),
                                                       start_new_session=True))
                self.specs.append(spec)
        finally:
            _STOP.hold = False
        if _STOP.pending:
            raise StopRequestedError(_STOP.pending)

    def poll(self) -> tuple[NodeSpec, int] | None:
        """The first node that has exited, with its code, or None."""
        for spec, process in zip(self.specs, self.processes, strict=True):
            code = process.poll()
            if code is not None:
                return spec, code
        return None

    def stop(self, grace_s: float = 10.0) -> dict[str, int]:
        """SIGINT every running node, then SIGTERM, then SIGKILL; returns the exit codes."""
        for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, 3.0),
                            (signal.SIGKILL, 3.0)):
            running = [p for p in self.processes if p.poll() is None]
            if not running:
                break
            for process in running:
                LOG.debug('sending %s to pid %d', sig.name, process.pid)
                process.send_signal(sig)
            deadline = time.monotonic() + wait_s
            for process in running:
                try:
                    process.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    LOG.warning('pid %d did not stop on %s', process.pid, sig.name)
        return {s.name: int(p.wait()) for s, p in zip(self.specs, self.processes, strict=True)}


class StopRequestedError(Exception):
    """Raised by the signal handler to leave the wait loop."""


class _StopState:
    """``hold``: a stop signal is only recorded in ``pending`` (while nodes are started)."""

    hold = False
    pending: str | None = None


_STOP = _StopState()


def _raise_stop(signum: int, _frame: object) -> None:
    name = signal.Signals(signum).name
    if _STOP.hold:
        _STOP.pending = name
        return
    raise StopRequestedError(name)


def run_graph(specs: Sequence[NodeSpec], argvs: Sequence[list[str]], env: Mapping[str, str],
              grace_s: float) -> tuple[tuple[NodeSpec, int] | None, dict[str, int]]:
    """Start the nodes, wait until one exits or a stop signal arrives, stop them all.

    Returns:
        The node that exited first with its code (None after a stop signal), and every node's
        exit code.
    """
    _STOP.pending = None
    previous = {sig: signal.signal(sig, _raise_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    graph = Graph()
    ended: tuple[NodeSpec, int] | None = None
    try:
        graph.start(specs, argvs, env)
        while True:
            ended = graph.poll()
            if ended is not None:
                break
            time.sleep(0.1)
        LOG.info('%s exited with code %d; stopping the graph', ended[0].name, ended[1])
    except StopRequestedError as stop:
        LOG.info('%s: stopping the graph', stop)
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not orphan nodes
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        codes = graph.stop(grace_s)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return ended, codes
