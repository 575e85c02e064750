"""``--loopback`` keeps the ``ROS_DOMAIN_ID`` the user exported; random only when unset.

The nodes started by ``uav-launch synthetic --loopback`` are found on the exported domain by
a helper node of the test (the ``dds_env`` domain, so everything stays on loopback).
"""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Callable

import pytest

from uav_common.dds_env import DOMAIN_ID_RANGE, DdsEnvError, loopback_dds_env, user_domain_id

pytestmark = pytest.mark.ros

PROCESS_TIMEOUT_S = 90.0


def test_keep_domain_id_keeps_the_users_and_only_then() -> None:
    assert loopback_dds_env(base={'ROS_DOMAIN_ID': '42'},
                            keep_domain_id=True)['ROS_DOMAIN_ID'] == '42'
    assert loopback_dds_env(base={'ROS_DOMAIN_ID': '0'}, keep_domain_id=True)[
        'ROS_DOMAIN_ID'] == '0'
    assert loopback_dds_env(7, base={'ROS_DOMAIN_ID': '42'},
                            keep_domain_id=True)['ROS_DOMAIN_ID'] == '7'  # explicit wins
    low, high = DOMAIN_ID_RANGE
    for base in ({}, {'ROS_DOMAIN_ID': ''}, {'ROS_DOMAIN_ID': '  '}):
        drawn = {int(loopback_dds_env(base=base, keep_domain_id=True)['ROS_DOMAIN_ID'])
                 for _ in range(30)}
        assert all(low <= d <= high for d in drawn) and len(drawn) > 1, (base, drawn)
    # without keep_domain_id (tests, benchmarks) the exported one is never reused
    drawn = {loopback_dds_env(base={'ROS_DOMAIN_ID': '42'})['ROS_DOMAIN_ID'] for _ in range(30)}
    assert drawn != {'42'}
    assert user_domain_id({'ROS_DOMAIN_ID': ' 12 '}) == 12
    for bad in ('abc', '-1', '233', '1.5'):
        with pytest.raises(DdsEnvError, match='ROS_DOMAIN_ID'):
            loopback_dds_env(base={'ROS_DOMAIN_ID': bad}, keep_domain_id=True)


def _launch(env: dict[str, str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, '-m', 'launch_scripts.launcher', 'synthetic', '--loopback',
         'predictor.use_model:=false'],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def test_launcher_loopback_runs_on_the_exported_domain(
        dds_env: dict[str, str], ros_context: object,
        wait_for: Callable[..., bool]) -> None:
    domain = dds_env['ROS_DOMAIN_ID']
    launcher = _launch(dict(dds_env))
    helper = ros_context.node('domain_probe')  # type: ignore[attr-defined]
    try:
        found = wait_for(lambda: {'generator', 'predictor'} <= set(helper.get_node_names()),
                         60.0, 0.1)
        launcher.send_signal(signal.SIGINT)
        log, _ = launcher.communicate(timeout=PROCESS_TIMEOUT_S)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert found, log
    assert f'uav-launch: loopback DDS, ROS_DOMAIN_ID={domain} (from the environment)' in log
    assert launcher.returncode == 0, log
    assert 'Traceback' not in log


def _node_names_on(domain: int, wanted: set[str], wait_for: Callable[..., bool]) -> bool:
    """True once ``wanted`` nodes are on ``domain`` (seen from a private rclpy context; the
    session's loopback settings stay in force, only the domain differs)."""
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node('random_domain_probe', context=context)
    try:
        return wait_for(lambda: wanted <= set(node.get_node_names()), 60.0, 0.1)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_launcher_loopback_draws_one_when_unset_and_refuses_a_bad_one(
        dds_env: dict[str, str], wait_for: Callable[..., bool]) -> None:
    env = {k: v for k, v in dds_env.items() if k != 'ROS_DOMAIN_ID'}
    launcher = _launch(env)
    try:
        assert launcher.stdout is not None
        first = launcher.stdout.readline()
        assert first.startswith('uav-launch: loopback DDS, ROS_DOMAIN_ID='), first
        assert first.rstrip().endswith('(random)'), first
        drawn = int(first.split('ROS_DOMAIN_ID=')[1].split()[0])
        assert DOMAIN_ID_RANGE[0] <= drawn <= DOMAIN_ID_RANGE[1]
        found = _node_names_on(drawn, {'generator', 'predictor'}, wait_for)
        launcher.send_signal(signal.SIGINT)
        rest, _ = launcher.communicate(timeout=PROCESS_TIMEOUT_S)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert found, rest
    assert launcher.returncode == 0, rest
    assert 'Traceback' not in rest

    result = subprocess.run(
        [sys.executable, '-m', 'launch_scripts.launcher', 'synthetic', '--loopback'],
        env={**dds_env, 'ROS_DOMAIN_ID': 'abc'}, capture_output=True, text=True,
        timeout=PROCESS_TIMEOUT_S)
    assert result.returncode == 2, result.stdout + result.stderr
    assert result.stderr.splitlines() == [
        "uav-launch: error: ROS_DOMAIN_ID='abc' is not an integer in 0..232"]
    assert 'starting' not in result.stdout
