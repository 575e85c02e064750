"""Shared fixtures: the project root and the shared real annotations beside it."""

from __future__ import annotations

from pathlib import Path

import pytest

PROJECT_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = (PROJECT_ROOT / '..' / 'shared' / 'data').resolve()


@pytest.fixture(scope='session')
def project_root() -> Path:
    return PROJECT_ROOT


@pytest.fixture(scope='session')
def shared_data() -> Path:
    """``../shared/data`` relative to the project root (the real Anti-UAV annotations)."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f'shared data not found at {SHARED_DATA}')
    return SHARED_DATA
