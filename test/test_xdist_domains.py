"""Parallel workers draw DDS domains from disjoint ranges (``UAV_TRAJ_DOMAIN_ID_RANGE``)."""

from __future__ import annotations

import os

import pytest
from xdist_domains import WHOLE_RANGE, worker_domain_range, worker_index

from uav_common.dds_env import (
    DOMAIN_ID_RANGE,
    DOMAIN_ID_RANGE_VAR,
    DdsEnvError,
    domain_id_range,
    loopback_dds_env,
    random_domain_id,
)


def test_the_range_variable_narrows_every_random_draw() -> None:
    base = {DOMAIN_ID_RANGE_VAR: '5-6'}
    assert domain_id_range(base) == (5, 6)
    assert {random_domain_id(base=base) for _ in range(60)} == {5, 6}
    drawn = {loopback_dds_env(base={**base, 'ROS_DOMAIN_ID': '42'})['ROS_DOMAIN_ID']
             for _ in range(60)}
    assert drawn == {'5', '6'}
    drawn = {loopback_dds_env(base=base, keep_domain_id=True)['ROS_DOMAIN_ID']
             for _ in range(60)}
    assert drawn == {'5', '6'}
    # the user's exported domain is kept whatever the range says
    assert loopback_dds_env(base={**base, 'ROS_DOMAIN_ID': '42'},
                            keep_domain_id=True)['ROS_DOMAIN_ID'] == '42'
    for unset in ({}, {DOMAIN_ID_RANGE_VAR: ''}, {DOMAIN_ID_RANGE_VAR: ' '}):
        assert domain_id_range(unset) == DOMAIN_ID_RANGE


@pytest.mark.parametrize('bad', ['abc', '7', '0-5', '9-8', '1-101', '1.5-3', '-3'])
def test_a_bad_range_is_an_error_naming_the_variable(bad: str) -> None:
    with pytest.raises(DdsEnvError, match=DOMAIN_ID_RANGE_VAR):
        domain_id_range({DOMAIN_ID_RANGE_VAR: bad})
    with pytest.raises(DdsEnvError, match=DOMAIN_ID_RANGE_VAR):
        loopback_dds_env(base={DOMAIN_ID_RANGE_VAR: bad})


@pytest.mark.parametrize('count', [1, 2, 3, 8, 50])
def test_worker_ranges_are_disjoint_and_inside_the_whole(count: int) -> None:
    ranges = [worker_domain_range(i, count, DOMAIN_ID_RANGE) for i in range(count)]
    ids = [d for low, high in ranges for d in range(low, high + 1)]
    assert len(ids) == len(set(ids))
    assert all(DOMAIN_ID_RANGE[0] <= d <= DOMAIN_ID_RANGE[1] for d in ids)
    assert all(high > low for low, high in ranges)
    with pytest.raises(ValueError, match='two or more'):
        worker_domain_range(count, count, DOMAIN_ID_RANGE)
    with pytest.raises(ValueError, match='two or more'):
        worker_domain_range(0, 51, DOMAIN_ID_RANGE)


def test_worker_ids() -> None:
    assert worker_index(None) is None and worker_index('') is None
    assert worker_index('gw0') == 0 and worker_index('gw12') == 12
    with pytest.raises(ValueError, match='worker id'):
        worker_index('master')


def test_this_process_draws_in_its_workers_range(pytestconfig: pytest.Config) -> None:
    """Under xdist, this worker draws from its own slice; run alone, from the whole range."""
    whole = pytestconfig.stash[WHOLE_RANGE]
    worker = worker_index(os.environ.get('PYTEST_XDIST_WORKER'))
    if worker is None:
        expected = whole
    else:
        expected = worker_domain_range(worker, int(os.environ['PYTEST_XDIST_WORKER_COUNT']),
                                       whole)
    assert domain_id_range() == expected
    low, high = expected
    assert all(low <= random_domain_id() <= high for _ in range(30))
