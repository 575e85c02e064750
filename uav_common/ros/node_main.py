"""The ``main()`` of every project node: init, spin, stop cleanly, shut down (Jazzy idiom).

``rclpy.init()``; build the node and spin it inside ``try``; Ctrl-C (``KeyboardInterrupt``) and
SIGTERM / context shutdown (``ExternalShutdownException``) are normal ways to stop a node and
exit 0; ``finally`` destroys the node and calls ``rclpy.try_shutdown()`` (a no-op when the
signal handler already shut the context down). See docs/ARCHITECTURE.md.

Two details keep a normal stop free of lines that look like errors:

* rclpy's signal handler shuts the context down itself, so the rosout publisher is gone by
  the time ``destroy_node`` logs a node's summary; rcl then prints "Failed to publish log
  message to rosout" for every line. When the context is already down, rcl logging is
  finished first (:func:`_console_only_logging`): the summary goes to the console only.
* rclpy's handler also passes SIGINT on to Python, which raises ``KeyboardInterrupt`` in
  whatever code runs next. Inside a callback of the C++ ``EventsExecutor`` that is caught and
  logged as ``[FATAL] Exception in 'timers' callback``; and a callback still running when the
  context goes down fails to publish (an ``RCLError``). A loop of short ``spin_once`` calls
  runs inside :func:`signals_end_loop` instead: there SIGINT and SIGTERM only end the loop,
  between callbacks, and the context stays up until the node is destroyed. The node is built
  inside it too: a signal that arrives then (a user's early Ctrl-C, or a launcher stopping a
  graph that is still starting) stops the node once it is built, instead of shutting the
  context down under its constructor, whose last log line would then fail to reach rosout.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

NodeT = TypeVar('NodeT', bound=Node)

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def signals_end_loop() -> Iterator[Callable[[], bool]]:
    """Yield ``running()``: True until SIGINT or SIGTERM arrives (or the context shuts down).

    For a loop of short ``spin_once`` calls (the C++ ``EventsExecutor``, whose ``spin()``
    would never return to Python)::

        with signals_end_loop() as running:
            while running():
                executor.spin_once(timeout_sec=0.1)

    Inside the block rclpy's own signal handlers are off and a signal only sets a flag, so
    no ``KeyboardInterrupt`` lands in a callback and the context is not shut down under a
    running callback. Afterwards the previous handlers (rclpy's) are back. Outside the main
    thread, where Python cannot take signals, it yields ``rclpy.ok`` and changes nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield rclpy.ok
        return
    from rclpy.signals import (
        get_current_signal_handlers_options,
        install_signal_handlers,
        uninstall_signal_handlers,
    )

    received: list[int] = []
    options = get_current_signal_handlers_options()
    uninstall_signal_handlers()
    previous = {sig: signal.signal(sig, lambda signum, _frame: received.append(signum))
                for sig in STOP_SIGNALS}
    try:
        yield lambda: not received and rclpy.ok()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        install_signal_handlers(options)


def spin_until_stopped(node: Node, executor: Any = None,
                       done: Callable[[], bool] = lambda: False) -> None:
    """Spin ``node`` until ``done()`` holds or SIGINT / SIGTERM arrives (or the context ends).

    Short ``spin_once`` calls inside :func:`signals_end_loop`: a signal only ends the loop
    between callbacks, so no ``KeyboardInterrupt`` lands inside one. That matters beyond tidy
    logs: a ``KeyboardInterrupt`` raised inside an ``import`` (a callback's first, lazy import
    of scipy, say) makes CPython end the process by SIGINT at exit (return code -2) even when
    the exception was caught and ``main`` returned 0.

    Args:
        node: The node to spin.
        executor: The executor to spin (``node`` already added to it); None builds a
            ``SingleThreadedExecutor`` inside the loop's signal handling (a signal that
            arrives while it is being built leaves no half-built executor behind) and shuts
            it down afterwards.
        done: Checked after every ``spin_once``; True ends the loop.
    """
    with signals_end_loop() as running:
        own = executor is None
        if own:
            from rclpy.executors import SingleThreadedExecutor

            executor = SingleThreadedExecutor()
            executor.add_node(node)
        try:
            while running() and not done():
                executor.spin_once(timeout_sec=0.1)
        finally:
            if own:
                executor.shutdown(timeout_sec=1.0)


def _console_only_logging(context: Any) -> None:
    """Finish rcl logging of ``context`` before the node is destroyed (idempotent).

    After a signal shut the context down ``Context.try_shutdown`` does nothing, so rcl
    logging would keep its rosout output handler, which fails on the dead context for every
    later line ("Failed to publish log message to rosout: publisher's context is invalid");
    and a signal can still arrive between a check of the context and the last log line.
    Afterwards lines go to the console only, in the same format.
    """
    with context._lock:  # what try_shutdown does after a shutdown of its own
        context._logging_fini()


def run_node(make_node: Callable[[], NodeT], spin: Callable[[NodeT], int | None],
             args: Sequence[str] | None, *, errors: tuple[type[Exception], ...],
             report: Callable[[NodeT | None, Exception], None]) -> int:
    """Run one node from ``rclpy.init`` to ``rclpy.try_shutdown`` and return the exit code.

    Args:
        make_node: Builds the node (after ``rclpy.init``).
        spin: Spins the node until it is done; returns the exit code (None means 0).
        args: Command-line arguments for ``rclpy.init`` (None: ``sys.argv``).
        errors: Exceptions that end the node with exit code 2 instead of a traceback.
        report: Tells the user about one of ``errors``; gets the node, or None when building
            it failed.

    Returns:
        0 on a normal stop, ``spin``'s code, or 2 after one of ``errors``.
    """
    rclpy.init(args=None if args is None else list(args))
    node: NodeT | None = None
    code: int | None = 0
    try:
        # A stop signal while the node is being built only ends it once it is built: rclpy's
        # handler would shut the context down under the constructor (a startup log line
        # then fails to reach rosout, an error-looking message) and leave a half-built node.
        with signals_end_loop() as running:
            node = make_node()
        if running():
            code = spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 0  # Ctrl-C / SIGTERM is a normal way to stop a node
    except errors as exc:
        report(node, exc)
        code = 2
    except _rclpy.RCLError:
        if rclpy.get_default_context().ok():
            raise
        # A signal shut the context down under a call that needed it (e.g. while the node
        # was being built): a stop like any other, not a crash.
        code = 0
    finally:
        # The shutdown summary goes to the console only, always: a signal may shut the
        # context down at any moment now (rclpy's handlers are back), and a line published
        # to rosout on a dead context fails with an error-looking message.
        _console_only_logging(rclpy.get_default_context())
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0 if code is None else code


def print_invalid_parameters(node_name: str) -> Callable[[Node | None, Exception], None]:
    """A ``report`` for :func:`run_node` that prints ``<node>: invalid parameters: <error>``."""

    def report(_node: Node | None, exc: Exception) -> None:
        print(f'{node_name}: invalid parameters: {exc}', file=sys.stderr)

    return report
