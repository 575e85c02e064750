"""The ``main()`` of every project node: init, spin, stop cleanly, shut down (Jazzy idiom).

``rclpy.init()``; build the node and spin it inside ``try``; Ctrl-C (``KeyboardInterrupt``) and
SIGTERM / context shutdown (``ExternalShutdownException``) are normal ways to stop a node and
exit 0; ``finally`` destroys the node and calls ``rclpy.try_shutdown()`` (a no-op when the
signal handler already shut the context down). See ARCHITECTURE.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from typing import TypeVar

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

NodeT = TypeVar('NodeT', bound=Node)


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
    rclpy.init(args=args)
    node: NodeT | None = None
    code: int | None = 0
    try:
        node = make_node()
        code = spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 0  # Ctrl-C / SIGTERM is a normal way to stop a node
    except errors as exc:
        report(node, exc)
        code = 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0 if code is None else code


def print_invalid_parameters(node_name: str) -> Callable[[Node | None, Exception], None]:
    """A ``report`` for :func:`run_node` that prints ``<node>: invalid parameters: <error>``."""

    def report(_node: Node | None, exc: Exception) -> None:
        print(f'{node_name}: invalid parameters: {exc}', file=sys.stderr)

    return report
