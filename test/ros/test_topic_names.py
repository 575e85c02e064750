"""The rclpy-free topic-name check agrees with rclpy's own (rcl/rmw) validation, and the node
configs refuse invalid topic names with a one-line error naming the parameter."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uav_common.errors import ConfigError
from uav_common.topic_names import TOPIC_MAX_LENGTH, topic_name_problem

EXAMPLES = 300
_alphabet = st.sampled_from([*'ab_Z09/~{} !-.é', '//', '/a', '/7'])
names = st.one_of(st.lists(_alphabet, max_size=12).map(''.join),
                  st.text(max_size=12),
                  st.integers(TOPIC_MAX_LENGTH - 3, TOPIC_MAX_LENGTH + 3).map(
                      lambda n: '/' + 'a' * (n - 1)))


def _rclpy_problem(name: str) -> str | None:
    """rclpy's verdict on ``name`` once expanded in the root namespace, as a node sees it."""
    from rclpy.impl.implementation_singleton import rclpy_implementation as impl

    relative = impl.rclpy_get_validation_error_for_topic_name(name)
    if relative is not None:
        return relative[0]
    if '{' in name or name.startswith('~'):
        return None  # substitutions and ~ expand to node-specific text: not comparable here
    full = name if name.startswith('/') else f'/{name}'
    result = impl.rclpy_get_validation_error_for_full_topic_name(full)
    return None if result is None else result[0]


@settings(max_examples=EXAMPLES, deadline=None)
@given(name=names)
def test_topic_name_check_agrees_with_rclpy(name: str) -> None:
    if '\x00' in name:
        return  # rclpy takes C strings
    ours = topic_name_problem(name)
    theirs = _rclpy_problem(name)
    if '{' in name or name.startswith('~'):
        if theirs is not None:
            assert ours is not None, (name, theirs)
        return
    assert (ours is None) == (theirs is None), (name, ours, theirs)


@pytest.mark.parametrize('name', ['/uav/observation', '/a_1/b2', 'relative/topic', '~/private',
                                  '/{node}/x'])
def test_valid_names(name: str) -> None:
    assert topic_name_problem(name) is None


def test_absolute_is_required_when_asked() -> None:
    assert 'absolute' in (topic_name_problem('relative', absolute=True) or '')


@pytest.mark.parametrize(('config', 'params', 'field'), [
    ('uav_predict.ros.predictor_config:PredictorNodeConfig',
     {'observation_topics': ('bad topic!',)}, 'observation_topics[0]'),
    ('uav_predict.ros.predictor_config:PredictorNodeConfig',
     {'camera_info_topics': ('/a//b',)}, 'camera_info_topics[0]'),
    ('uav_predict.ros.evaluator_node:EvaluatorConfig',
     {'bag': 'x', 'topic': '/bad topic!'}, 'topic'),
    ('uav_predict.ros.evaluator_node:EvaluatorConfig',
     {'bag': 'x', 'predictions_topic': '/7up'}, 'predictions_topic'),
    ('uav_synth.ros.generator_config:GeneratorNodeConfig', {'namespace': '/bad ns!'},
     'namespace'),
])
def test_node_configs_refuse_invalid_topic_names(config: str, params: dict, field: str) -> None:
    import importlib

    module, name = config.split(':')
    cls = getattr(importlib.import_module(module), name)
    with pytest.raises(ConfigError, match=rf'^{re.escape(field)}=.*valid ROS 2 topic'):
        cls(**params)


@pytest.mark.ros
def test_predictor_node_with_an_invalid_topic_exits_with_one_line(dds_env: dict) -> None:
    """The real node process: exit code 2 and one line, no rclpy traceback."""
    result = subprocess.run(
        [sys.executable, '-m', 'uav_predict.ros.predictor_node', '--ros-args', '-p',
         "observation_topics:=['bad topic!']", '-p', 'use_model:=false'],
        env=dds_env, capture_output=True, text=True, timeout=60, check=False)
    assert result.returncode == 2, result.stderr
    assert 'Traceback' not in result.stderr
    assert "observation_topics[0]='bad topic!' is invalid" in result.stderr


SAMPLE_BAG = Path(__file__).resolve().parents[2] / 'bags' / 'anti_uav410_val_sample'


def _node(module: str, env: dict, *params: str) -> subprocess.CompletedProcess[str]:
    argv = [sys.executable, '-m', module, '--ros-args']
    for param in params:
        argv += ['-p', param]
    return subprocess.run(argv, env=env, capture_output=True, text=True, timeout=120,
                          check=False)


@pytest.mark.ros
def test_generator_node_with_an_invalid_namespace_exits_with_one_line(dds_env: dict) -> None:
    result = _node('uav_synth.ros.generator_node', dds_env, 'namespace:=/bad ns!', 'count:=1')
    assert result.returncode == 2 and 'Traceback' not in result.stderr, result.stderr
    assert "namespace='/bad ns!' is invalid: must be a valid ROS 2 topic name" in result.stderr


@pytest.mark.ros
@pytest.mark.parametrize(('params', 'expected'), [
    (('topic:=/bad topic!',), "topic='/bad topic!' is invalid: must be a valid ROS 2 topic"),
    (('metadata',), 'its metadata.yaml (or a message) is not readable text'),
    (('rate:=true',), "Trying to set parameter 'rate' to 'True' of type 'BOOL'"),
], ids=['topic', 'garbage_metadata', 'bool_rate'])
def test_evaluator_node_on_bad_input_exits_with_one_line(dds_env: dict, tmp_path: Path,
                                                         params: tuple[str, ...],
                                                         expected: str) -> None:
    bag = SAMPLE_BAG
    if params == ('metadata',):
        bag = tmp_path / 'bag'
        shutil.copytree(SAMPLE_BAG, bag)
        (bag / 'metadata.yaml').write_bytes(bytes(range(128, 256)) * 8)
        params = ()
    result = _node('uav_predict.ros.evaluator_node', dds_env, f'bag:={bag}',
                   f'output_dir:={tmp_path / "out"}', 'model:=kalman_cv', *params)
    assert result.returncode == 2 and 'Traceback' not in result.stderr, result.stderr
    assert expected in result.stderr, result.stderr
    assert not (tmp_path / 'out').exists()
