"""Test support: the live descendants of a process, read from ``/proc`` (Linux only).

A process is identified by ``(pid, start time)`` so that a reused pid is not mistaken for a
survivor, and a zombie counts as gone (it runs no code and holds no memory; whether it is
reaped depends on who adopted it).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

PROC = Path('/proc')


def _stat(pid: int) -> tuple[str, int, int] | None:
    """``(state, ppid, start time)`` of ``pid``, or None if it is gone."""
    try:
        text = (PROC / str(pid) / 'stat').read_text()
    except OSError:
        return None
    # The command name (field 2) may contain spaces and parentheses: split after the last ')'.
    fields = text[text.rindex(')') + 2:].split()
    return fields[0], int(fields[1]), int(fields[19])


def descendants(pid: int) -> set[tuple[int, int]]:
    """``(pid, start time)`` of every live (non-zombie) descendant of ``pid``."""
    parents: dict[int, list[tuple[int, int, str]]] = {}
    for entry in PROC.iterdir():
        if entry.name.isdigit():
            info = _stat(int(entry.name))
            if info is not None:
                parents.setdefault(info[1], []).append((int(entry.name), info[2], info[0]))
    found: set[tuple[int, int]] = set()
    todo = [pid]
    while todo:
        for child, start, state in parents.get(todo.pop(), []):
            if state != 'Z':
                found.add((child, start))
            todo.append(child)
    return found


def command_line(pid: int) -> str:
    """The command line of ``pid`` (arguments joined by spaces), '' if it is gone."""
    try:
        return (PROC / str(pid) / 'cmdline').read_bytes().replace(b'\0', b' ').decode(
            errors='replace').strip()
    except OSError:
        return ''


def alive(processes: set[tuple[int, int]]) -> set[tuple[int, int]]:
    """The processes of ``processes`` still running (same pid and start time, not a zombie)."""
    survivors = set()
    for pid, start in processes:
        info = _stat(pid)
        if info is not None and info[2] == start and info[0] != 'Z':
            survivors.add((pid, start))
    return survivors


def wait_until(condition: Callable[[], object], timeout_s: float, step_s: float = 0.05) -> float:
    """Poll ``condition`` until it is true; return the seconds waited.

    Raises:
        TimeoutError: If it is still false after ``timeout_s``.
    """
    started = time.monotonic()
    while not condition():
        if time.monotonic() - started > timeout_s:
            msg = f'condition still false after {timeout_s} s'
            raise TimeoutError(msg)
        time.sleep(step_s)
    return time.monotonic() - started


def kill_all(processes: set[tuple[int, int]]) -> None:
    """SIGKILL whatever of ``processes`` still runs (cleanup after a failed test)."""
    for pid, _ in alive(processes):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def stop(process: subprocess.Popen[bytes]) -> None:
    """Kill ``process`` if it still runs and reap it."""
    if process.poll() is None:
        process.kill()
    process.wait(timeout=30)


def interrupt(process: subprocess.Popen[str], timeout_s: float = 20.0) -> str:
    """Send SIGINT (a Ctrl-C) to ``process``, wait for it (kill it after ``timeout_s``) and
    return what it printed."""
    process.send_signal(signal.SIGINT)
    try:
        output, _ = process.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        process.kill()
        output, _ = process.communicate()
    return output
