"""Shared fixtures: the project root and the shared real annotations beside it.

Under pytest-xdist each worker gets a DDS domain range of its own (see ``xdist_domains.py``).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from xdist_domains import WHOLE_RANGE, worker_domain_range, worker_index

from uav_common.dds_env import DOMAIN_ID_RANGE_VAR, domain_id_range

PROJECT_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = (PROJECT_ROOT / '..' / 'shared' / 'data').resolve()


def pytest_configure(config: pytest.Config) -> None:
    """In an xdist worker, narrow the random DDS domain draws to the worker's own slice."""
    config.stash[WHOLE_RANGE] = whole = domain_id_range()
    index = worker_index(os.environ.get('PYTEST_XDIST_WORKER'))
    if index is None:
        return
    count = int(os.environ['PYTEST_XDIST_WORKER_COUNT'])
    low, high = worker_domain_range(index, count, whole)
    os.environ[DOMAIN_ID_RANGE_VAR] = f'{low}-{high}'


@pytest.fixture(scope='session')
def project_root() -> Path:
    return PROJECT_ROOT


@pytest.fixture(scope='session')
def shared_data() -> Path:
    """``../shared/data`` relative to the project root (the real Anti-UAV annotations)."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f'shared data not found at {SHARED_DATA}')
    return SHARED_DATA
