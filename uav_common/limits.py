"""Bounds of the sizes a command may be asked for: seeds, worker processes, memory and disk.

- :func:`check_seed`: every ``--seed`` of both command lines takes ``0 .. 2**63 - 1``
  (:data:`SEED_MAX`): datasets store their seed as int64, and one range for every seed keeps
  a seed that works for one command from failing in the next.
- :func:`capped_workers`: worker processes beyond the cores this process may run on (its CPU
  affinity) or beyond the tasks there are only cost memory and start-up; the count is cut and
  one log line says so.
- :func:`available_memory_bytes`, :func:`free_disk_bytes` and :func:`check_room`: what a
  command compares its estimated needs with before starting work it could not finish.
"""

from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path
from typing import Any

from uav_common.configuration import require

LOG = logging.getLogger(__name__)

SEED_MAX = 2**63 - 1
"""Largest seed any command accepts (the largest int64)."""


def check_seed(value: Any, option: str = '--seed') -> int:
    """``value`` if it is an integer from 0 to :data:`SEED_MAX`.

    Raises:
        ConfigError: Naming ``option`` and the value otherwise (one line on the command line).
    """
    require(isinstance(value, int) and not isinstance(value, bool) and 0 <= value <= SEED_MAX,
            option, value, f'an integer from 0 to {SEED_MAX} (2**63 - 1)')
    return int(value)


def usable_cores() -> int:
    """The CPUs this process may run on (its affinity mask where the system has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # no sched_getaffinity (macOS, Windows)
        return max(1, os.cpu_count() or 1)


def capped_workers(requested: int, tasks: int, *, what: str = 'workers',
                   tasks_name: str = 'tasks') -> int:
    """``requested`` worker processes cut to :func:`usable_cores` and to ``tasks`` (at least
    1); when cut, one INFO log line names the request, the result and why.

    Args:
        requested: The worker count asked for (validated by the caller, >= 1).
        tasks: Units of work that can run at the same time (trajectories, members).
        what: The request's name in the log line (``--workers``).
        tasks_name: What ``tasks`` counts, for the log line.
    """
    cores = usable_cores()
    used = max(1, min(requested, cores, tasks))
    if used < requested:
        limits = [f'usable cores: {cores}'] if used == cores else []
        if used == max(1, tasks):
            limits.append(f'{tasks_name}: {tasks}')
        LOG.info('%s %d capped at %d (%s)', what, requested, used, ', '.join(limits))
    return used


def available_memory_bytes() -> int | None:
    """Memory the system can give a process without swapping, bytes, or None if unknown.

    Linux: ``MemAvailable`` of ``/proc/meminfo`` (free memory plus the reclaimable caches);
    elsewhere the free physical pages (``os.sysconf``), a lower bound.
    """
    try:
        with open('/proc/meminfo', encoding='ascii') as handle:
            for line in handle:
                if line.startswith('MemAvailable:'):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf('SC_AVPHYS_PAGES')) * int(os.sysconf('SC_PAGE_SIZE'))
    except (AttributeError, ValueError, OSError):
        return None


def free_disk_bytes(path: str | Path) -> tuple[int, Path] | None:
    """``(bytes free to this user, the folder measured)`` on the file system ``path`` would be
    created on (its nearest existing ancestor), or None if that cannot be measured."""
    folder = Path(os.path.abspath(path))
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        folder = folder.parent
    try:
        return shutil.disk_usage(folder).free, folder
    except OSError:
        return None


def check_room(disk_bytes: float, memory_bytes: float, out: str | Path, what: str,
               error: type[Exception]) -> None:
    """Raise ``error`` (one line, naming ``what`` and the sizes) if ``disk_bytes`` exceed
    the free disk where ``out`` is created or ``memory_bytes`` the available memory (a check
    that cannot be measured on this system is skipped)."""
    disk = free_disk_bytes(out)
    memory = available_memory_bytes()
    if disk is not None and disk_bytes > disk[0]:
        msg = (f'{what} does not fit: it needs about {format_bytes(disk_bytes)} on disk, more '
               f'than the {format_bytes(disk[0])} free on {disk[1]}')
        raise error(msg)
    if memory is not None and memory_bytes > memory:
        msg = (f'{what} does not fit: it needs about {format_bytes(memory_bytes)} of memory, '
               f'more than the {format_bytes(memory)} available')
        raise error(msg)


def format_bytes(n: float) -> str:
    """``n`` bytes for a message: ``512 B``, ``1.5 KB``, ``3.2 GB``, ``2.1e+08 TB``."""
    for unit in ('B', 'KB', 'MB', 'GB'):
        if abs(n) < 1000:
            return f'{n:.0f} {unit}' if unit == 'B' else f'{n:.1f} {unit}'
        n /= 1000
    return f'{n:.1f} TB' if abs(n) < 1e6 else f'{n:.1e} TB'
