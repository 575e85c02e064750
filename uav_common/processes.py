"""Worker processes that die with their parent, and prompt stopping of workers.

A worker process (``multiprocessing`` or ``ProcessPoolExecutor``) outlives a parent killed by
SIGKILL or SIGTERM: nothing runs in the parent to stop it, and it keeps computing, holding
memory and writing files. :func:`bind_to_parent`, called first thing in the worker, prevents
that:

* On Linux, ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` asks the kernel to SIGKILL the worker when
  its parent dies. Strictly, when the parent *thread* that started the worker exits, so start
  workers from a thread that lives as long as they do (normally the main thread).
* Elsewhere (no ``prctl``), a daemon thread polls ``os.getppid()`` once a second.
* Either way, a worker whose parent died before the binding took effect (the window between
  fork and prctl) exits at once: the worker checks ``os.getppid()`` against the parent's pid.

It also makes the worker ignore SIGINT. A Ctrl-C reaches the whole foreground process group;
only the parent should react to it, by stopping its workers (:func:`kill_processes`) instead
of waiting for their current task.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Iterable
from multiprocessing.process import BaseProcess

from uav_common.files import pid_alive

logger = logging.getLogger(__name__)

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
PARENT_POLL_S = 1.0  # the fallback's polling period


def _set_parent_death_signal(signal_number: int) -> bool:
    """``prctl(PR_SET_PDEATHSIG, signal_number)``; False where that is not available."""
    if not sys.platform.startswith('linux'):
        return False
    try:
        libc = _libc()
        result = libc.prctl(PR_SET_PDEATHSIG, signal_number, 0, 0, 0)
    except (OSError, AttributeError) as exc:
        logger.debug('prctl unavailable (%s): polling the parent instead', exc)
        return False
    if result != 0:
        logger.debug('prctl(PR_SET_PDEATHSIG) failed (%s): polling the parent instead',
                     os.strerror(ctypes.get_errno()))
        return False
    return True


def _libc() -> ctypes.CDLL:
    """The C library, by its glibc name first: ``ctypes.util.find_library`` runs
    ``ldconfig`` in a forked child, a process more in every worker's start (and, for an
    instant, one with the parent's command line)."""
    try:
        return ctypes.CDLL('libc.so.6', use_errno=True)
    except OSError:
        return ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6', use_errno=True)


def _watch_parent(parent_pid: int) -> None:
    """Exit the process as soon as ``parent_pid`` is no longer its parent."""
    while os.getppid() == parent_pid:
        time.sleep(PARENT_POLL_S)
    os._exit(1)


def bind_to_parent(parent_pid: int) -> None:
    """Make this (worker) process die with ``parent_pid`` and ignore SIGINT.

    Call it first in the worker (e.g. as a pool's ``initializer``), with the parent's
    ``os.getpid()`` taken in the parent. Exits the process at once (status 1) if the parent
    is already gone.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if not _set_parent_death_signal(signal.SIGKILL):
        threading.Thread(target=_watch_parent, args=(parent_pid,), name='parent-watch',
                         daemon=True).start()
    if os.getppid() != parent_pid:  # the parent died before the binding took effect
        os._exit(1)


def kill_processes(processes: Iterable[BaseProcess], timeout_s: float = 5.0) -> list[int]:
    """SIGKILL every process of ``processes`` that still runs and wait for it (reap it).

    Returns:
        The pids of the processes still not reaped after ``timeout_s`` (normally none).
    """
    processes = [p for p in processes if p.pid is not None]  # skip ones never started
    for process in processes:
        try:
            if process.is_alive():
                process.kill()
        except (ValueError, ProcessLookupError):  # closed, or it exited meanwhile
            continue
    deadline = time.monotonic() + timeout_s
    stuck = []
    for process in processes:
        try:
            process.join(max(0.0, deadline - time.monotonic()))
            # (a process another thread reaped, as a pool's manager thread joins the workers it
            # sees die, looks alive to its handle forever: its own waitpid fails)
            if process.is_alive() and pid_alive(int(process.pid or 0)):
                stuck.append(int(process.pid or 0))
        except ValueError:  # closed
            continue
    if stuck:
        logger.warning('worker process(es) %s did not exit after SIGKILL', stuck)
    return stuck
