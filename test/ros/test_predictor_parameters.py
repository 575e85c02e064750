"""No parameter ends the predictor: random numeric values at start-up (``--ros-args -p``) and at
run time (``set_parameters`` from another node), against a real node process on loopback DDS.

A value outside a parameter's documented range is refused (start-up: one line and exit code 2;
run time: a SetParametersResult with a reason) before anything is sized by it; a value inside
is taken; either way the process stays small and still answers an observation.
"""

from __future__ import annotations

import math
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from process_tree import interrupt

pytestmark = pytest.mark.ros

FRAME_NS = 33_333_333
TOPIC = '/params/observation'
#: Seconds without an answer before an observation is sent again as a new frame.
RESEND_S = 1.0
#: Resident memory the node may add over its own start-up size while the test runs (every
#: value in range sizes far less; 100,000,000 points of history alone would be 1.6 GB).
RSS_SLACK_KB = 300_000


def _numeric_specs():
    from uav_common.ros.parameters import parameter_specs
    from uav_predict.ros.predictor_config import PredictorNodeConfig

    return [spec for spec in parameter_specs(PredictorNodeConfig) if spec.bounds is not None]


SPECS = {spec.name: spec for spec in _numeric_specs()}


def _accepted(values: dict[str, object]) -> bool:
    """Whether the predictor's config takes these parameter values (the contract)."""
    from uav_common.errors import ConfigError
    from uav_common.ros.parameters import config_from_values, parameter_specs
    from uav_predict.ros.predictor_config import PredictorNodeConfig

    try:
        config_from_values(PredictorNodeConfig, parameter_specs(PredictorNodeConfig), values)
    except ConfigError:
        return False
    return True


def _in_range(name: str, value: object) -> bool:
    spec = SPECS[name]
    return spec.bounds.admits(value, integer=spec.hint is int)


@st.composite
def numeric_values(draw, *, finite: bool = False):
    """``(parameter name, value)``: a numeric parameter of the predictor and a value near or
    far outside its range, of the field's type or the other numeric type."""
    name = draw(st.sampled_from(sorted(SPECS)))
    bounds = SPECS[name].bounds
    edges = [bounds.low, bounds.high, bounds.high + 1, bounds.low - 1, 0, 10**8, 10**9]
    integers = st.one_of(st.sampled_from([int(e) for e in edges]),
                         st.integers(int(bounds.low), int(bounds.high)),
                         st.integers(-2**63, 2**63 - 1))
    floats = st.one_of(st.sampled_from([float(e) for e in edges] + [1e-9, 1e300]),
                       st.floats(bounds.low, bounds.high),
                       st.floats(allow_nan=not finite, allow_infinity=not finite))
    return name, draw(integers if SPECS[name].hint is int or draw(st.booleans()) else floats)


def _rss_kb(pid: int) -> int:
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1])
    msg = f'no VmRSS for {pid}'
    raise AssertionError(msg)


def _yaml_value(value: int | float) -> str:
    """``value`` as rcl's parameter parser reads it back (a float always with a '.')."""
    return str(value) if isinstance(value, int) else f'{value:.17e}'


class Client:
    """Publishes observations, collects the predictions and sets the predictor's parameters."""

    def __init__(self, harness):
        from geometry_msgs.msg import PointStamped
        from rclpy.parameter_client import AsyncParameterClient
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import PointCloud2

        from uav_predict.ros.predictor_config import prediction_topics

        self.node = harness.node('parameter_probe')
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.lock = threading.Lock()
        self.stamps: list[int] = []
        self.publisher = self.node.create_publisher(PointStamped, TOPIC, qos)
        self.subscription = self.node.create_subscription(
            PointCloud2, prediction_topics(TOPIC)[0], self._collect, qos)
        self.parameters = AsyncParameterClient(self.node, '/predictor')
        self.frame = 0

    def _collect(self, msg):
        from uav_common.ros.messages import stamp_to_ns

        with self.lock:
            self.stamps.append(stamp_to_ns(msg.header.stamp))

    def connected(self) -> bool:
        return (self.publisher.get_subscription_count() > 0
                and self.subscription.get_publisher_count() > 0)

    def answers(self, wait_for) -> bool:
        """Send the next observation; whether its prediction arrives.

        Sent again as a new frame each second without an answer: ``connected`` can already
        hold through a stopped predictor that the graph has not dropped yet, and a node that
        matches only after a message was sent never gets that one (volatile QoS).
        """
        from uav_predict.ros.conversions import observation_to_msg

        sent: list[int] = []
        last_sent = [0.0]

        def send() -> None:
            self.frame += 1
            sent.append(self.frame * FRAME_NS)
            last_sent[0] = time.monotonic()
            self.publisher.publish(observation_to_msg(sent[-1], (100.0 + self.frame, 50.0),
                                                      'cam'))

        def answered():
            with self.lock:
                if any(stamp in self.stamps for stamp in sent):
                    return True
            if time.monotonic() - last_sent[0] > RESEND_S:
                send()
            return False
        send()
        return wait_for(answered, timeout_s=20.0)

    def set(self, wait_for, name: str, value: object):
        from rclpy.parameter import Parameter

        future = self.parameters.set_parameters([Parameter(name, value=value)])
        assert wait_for(future.done, timeout_s=20.0), f'no answer to setting {name}'
        (result,) = future.result().results
        return result


def _predictor(dds_env, project_root, log_path: Path, *parameters: str) -> subprocess.Popen:
    argv = [sys.executable, '-m', 'uav_predict.ros.predictor_node', '--ros-args',
            '-p', 'use_model:=false', '-p', f"observation_topics:=['{TOPIC}']",
            '-p', 'diagnostics_period_s:=0.0']
    for parameter in parameters:
        argv += ['-p', parameter]
    log = log_path.open('w')  # a file, not a pipe: a full pipe would block the node
    return subprocess.Popen(argv, env=dds_env, cwd=project_root, stdout=log,
                            stderr=subprocess.STDOUT, text=True)


def _stop(process: subprocess.Popen, log_path: Path) -> str:
    if process.poll() is None:
        interrupt(process)
    process.wait(timeout=30)
    return log_path.read_text()


def test_every_numeric_parameter_has_a_finite_range_that_holds_its_default():
    from uav_common.ros.parameters import parameter_specs
    from uav_predict.ros.predictor_config import PredictorNodeConfig

    numbers = [s.name for s in parameter_specs(PredictorNodeConfig) if s.hint in (int, float)]
    assert sorted(numbers) == sorted(SPECS)
    for name, spec in SPECS.items():
        assert math.isfinite(spec.bounds.high) and _in_range(name, spec.default), name


@pytest.mark.slow
@settings(max_examples=8, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(numeric_values(finite=True))
@example(('tracker.history', 10**9))
@example(('ellipse_segments', 10**8))
@example(('horizon', 10**9))
@example(('tracker.history', 1000))
def test_startup_values_are_refused_in_one_line_or_taken(ros_context, wait_for, dds_env,
                                                         project_root, tmp_path, drawn):
    name, value = drawn
    accepted = _accepted({name: value})
    if not _in_range(name, value):
        assert not accepted, f'{name}={value} is out of range but accepted'
    log_path = tmp_path / f'predictor-{name}.log'
    process = _predictor(dds_env, project_root, log_path, f'{name}:={_yaml_value(value)}')
    try:
        if accepted:
            client = Client(ros_context)
            assert wait_for(client.connected, timeout_s=30.0), 'no discovery'
            assert client.answers(wait_for), f'no answer with {name}={value}'
            assert process.poll() is None, 'the node exited'
        else:
            process.wait(timeout=60)
    finally:
        output = _stop(process, log_path)
        for node in ros_context.nodes:
            ros_context.executor.remove_node(node)
            node.destroy_node()
        ros_context.nodes.clear()
    assert 'Traceback' not in output and '[FATAL]' not in output, output
    if accepted:
        assert process.returncode == 0, output
    else:
        assert process.returncode == 2, output
        lines = output.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith('predictor: invalid parameters: ')
        assert name in lines[0], output


def _assert_described_ranges(client, wait_for) -> None:
    """What ``ros2 param describe`` shows: every numeric parameter's range."""
    future = client.parameters.describe_parameters(sorted(SPECS))
    assert wait_for(future.done, timeout_s=20.0)
    for descriptor in future.result().descriptors:
        spec = SPECS[descriptor.name]
        ranges = descriptor.integer_range if spec.hint is int else descriptor.floating_point_range
        assert len(ranges) == 1, descriptor
        assert ranges[0].to_value == spec.bounds.high, descriptor
        assert ranges[0].from_value == (0 if spec.bounds.zero_off else spec.bounds.low)


def test_runtime_values_are_refused_with_a_reason_or_taken(ros_context, wait_for, dds_env,
                                                           project_root, tmp_path):
    from uav_predict.ros.predictor_config import READ_ONLY

    log_path = tmp_path / 'predictor.log'
    process = _predictor(dds_env, project_root, log_path, 'publish_markers:=true')
    try:
        client = Client(ros_context)
        assert wait_for(client.connected, timeout_s=30.0), 'no discovery with the node'
        assert wait_for(client.parameters.wait_for_services, timeout_s=30.0)
        assert client.answers(wait_for)
        _assert_described_ranges(client, wait_for)
        baseline = _rss_kb(process.pid)
        taken: dict[str, object] = {'use_model': False, 'observation_topics': [TOPIC]}

        @settings(max_examples=60, deadline=None)
        @given(numeric_values())
        @example(('tracker.history', 100_000_000))
        @example(('ellipse_segments', 100_000_000))
        @example(('tracker.max_tracks', 100_000))
        @example(('tracker.history', 1000))
        def check(drawn):
            name, value = drawn
            expected = name.split('.')[0] not in READ_ONLY and _accepted({**taken, name: value})
            if not _in_range(name, value):
                assert not expected
            result = client.set(wait_for, name, value)
            assert result.successful == expected, (name, value, result.reason)
            if expected:
                taken[name] = value
            else:
                # names the parameter (a limit on two, history x max_tracks, names both)
                leaf = name.split('.')[-1]
                assert leaf in result.reason and '\n' not in result.reason, result.reason
            assert process.poll() is None, 'the node exited'
            assert client.answers(wait_for), f'no answer after {name}={value!r}'
            assert _rss_kb(process.pid) < baseline + RSS_SLACK_KB

        check()
    finally:
        output = _stop(process, log_path)
    assert process.returncode == 0, output
    assert 'Traceback' not in output and '[FATAL]' not in output, output

