"""Disjoint DDS domain ranges for the suite's parallel workers (pytest-xdist).

Every test that starts DDS draws its ``ROS_DOMAIN_ID`` with
:func:`uav_common.dds_env.random_domain_id`, which honours ``UAV_TRAJ_DOMAIN_ID_RANGE``. The
top-level conftest sets that variable in each xdist worker to the worker's own slice of the
range, so the nodes of two tests running at the same time never meet on one domain (the
evaluator's graph-trust checks would fail if they did). Subprocesses inherit the variable, so
a launcher that draws its own domain stays in the slice too.
"""

from __future__ import annotations

import re

import pytest

#: The range the workers' slices are cut from (what the run was started with).
WHOLE_RANGE = pytest.StashKey[tuple[int, int]]()


def worker_index(worker: str | None) -> int | None:
    """0 for xdist's ``gw0``, 1 for ``gw1``, ...; None outside xdist (``PYTEST_XDIST_WORKER``)."""
    if not worker:
        return None
    match = re.fullmatch(r'gw(\d+)', worker)
    if match is None:
        msg = f'unexpected xdist worker id {worker!r}'
        raise ValueError(msg)
    return int(match.group(1))


def worker_domain_range(index: int, count: int, whole: tuple[int, int]) -> tuple[int, int]:
    """Worker ``index``'s slice (inclusive) of ``whole`` when ``count`` workers share it."""
    low, high = whole
    size = (high - low + 1) // count
    if not 0 <= index < count or size < 2:
        msg = f'cannot give worker {index} of {count} two or more domain ids of {low}-{high}'
        raise ValueError(msg)
    start = low + index * size
    return start, start + size - 1
