"""benchmarks/bench_ros_latency.py --multi-target: the JSON it writes, and its CDR shortcuts
(benchmarks/ros_multi_target.py).

The benchmark runs as the user runs it (a subprocess that starts the predictor and the echo as
processes of their own), on a loopback domain of its own, with a Kalman-only predictor so that
it takes a few seconds.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from uav_common.dds_env import random_domain_id

pytestmark = pytest.mark.ros

BENCH = Path(__file__).resolve().parents[2] / 'benchmarks' / 'bench_ros_latency.py'
KEYS = {'p50_ms', 'p99_ms', 'sent', 'answered', 'echo_p99_ms', 'tracks', 'rate_hz'}


def private_env(dds_env: dict[str, str]) -> dict[str, str]:
    """The session's loopback environment on another random domain (no stale nodes)."""
    env = dict(dds_env)
    domain = random_domain_id()
    while str(domain) == dds_env['ROS_DOMAIN_ID']:
        domain = random_domain_id()
    env['UAV_TRAJ_BENCH_DOMAIN'] = str(domain)
    return env


def run_bench(dds_env: dict[str, str], out: Path, *extra: str) -> dict:
    argv = [sys.executable, str(BENCH), '--multi-target', '--tracks', '5', '--rate', '30',
            '--duration', '2', '--warmup', '0.5', '--json', str(out), *extra]
    done = subprocess.run(argv, env=private_env(dds_env), capture_output=True, text=True,
                          timeout=180, check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    return json.loads(out.read_text())


@pytest.mark.slow
def test_multi_target_json_kalman_only(dds_env, tmp_path):
    result = run_bench(dds_env, tmp_path / 'bench.json', '--kalman-only')
    assert result.keys() >= KEYS
    assert (result['tracks'], result['rate_hz']) == (5, 30.0)
    assert result['sent'] == 60 and result['answered'] == result['sent']
    assert result['lost'] == 0
    # the predictor answered every frame with a forecast of every track (12 Kalman steps)
    assert result['answer_points'] == 5 * 12
    assert result['predictor_model']['model'] == 'kalman_cv'
    assert result['last_answer'] == {'tracks': 5, 'steps': [12], 'components': {'1': 5}}
    assert 0 < result['p50_ms'] <= result['p99_ms']
    echo = result['echo']
    assert echo['answered'] == echo['sent'] == 60
    assert echo['answer_points'] == result['answer_points']  # same message sizes
    assert result['echo_p99_ms'] == echo['p99_ms'] > 0
    assert len(result['loadavg_before']) == 3


def test_echo_only_json(dds_env, tmp_path):
    result = run_bench(dds_env, tmp_path / 'echo.json', '--echo-only', '--answer-points',
                       '1000')
    assert result.keys() >= KEYS
    assert result['answered'] == result['sent'] == 0  # no predictor was run
    assert result['echo']['answered'] == result['echo']['sent'] == 60
    assert result['echo']['answer_points'] == 1000


def test_cdr_shortcuts_match_the_serialised_messages(dds_env, monkeypatch):
    # Importing the benchmark applies the loopback environment: keep the session's domain.
    monkeypatch.setenv('UAV_TRAJ_BENCH_DOMAIN', dds_env['ROS_DOMAIN_ID'])
    monkeypatch.syspath_prepend(str(BENCH.parent))  # the scripts import their siblings by name
    spec = importlib.util.spec_from_file_location('ros_multi_target',
                                                  BENCH.with_name('ros_multi_target.py'))
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import PointCloud2

    from uav_common.ros.messages import stamp_to_ns
    from uav_predict.ros.conversions import detections_to_cloud

    for frame_id in ('', 'c', 'cam', 'camera_optical'):  # every padding of the string
        msg = detections_to_cloud(1_234_567_890_123, frame_id, [3, 1], [[1.0, 2.0], [3, 4]])
        raw = serialize_message(msg)
        assert bench.cdr_stamp_ns(raw) == 1_234_567_890_123
        assert bench.cdr_cloud_width(raw) == 2
    template = bench.answer_template(7)
    answer = deserialize_message(bytes(template), PointCloud2)
    assert (answer.width, answer.point_step, len(answer.data)) == (7, 36, 7 * 36)
    assert [f.name for f in answer.fields][:2] == ['id', 'step']
    template[4:12] = raw[4:12]
    assert stamp_to_ns(deserialize_message(bytes(template), PointCloud2).header.stamp) \
        == 1_234_567_890_123
