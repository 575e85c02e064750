"""The generator's own numbers have ranges: a count of streams that would build millions of
publishers, or a speed-up that would make its timer spin, ends the start-up in one line (exit
code 2) before anything is built."""

from __future__ import annotations

import subprocess
import sys

import pytest

pytestmark = pytest.mark.ros


@pytest.mark.parametrize(('parameter', 'expected'), [
    ('targets:=100000000', 'targets=100000000 is invalid: must be an integer in 1..1000'),
    ('uavs:=100000000', 'uavs=100000000 is invalid: must be an integer in 1..1000'),
    ('speedup:=1.0e300', 'speedup=1e+300 is invalid: must be a number in (0, 1000]'),
])
def test_out_of_range_start_parameters_end_the_start_in_one_line(dds_env, project_root,
                                                                 parameter, expected):
    command = [sys.executable, '-m', 'uav_synth.ros.generator_node', '--ros-args',
               '-p', parameter, '-p', 'count:=1']
    # a functional deadline: building 10^8 targets ran for minutes and gigabytes
    result = subprocess.run(command, env=dds_env, cwd=project_root, capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 2, result.stdout + result.stderr
    assert result.stderr.strip() == f'generator: invalid parameters: {expected}', result.stderr


def test_the_generator_ranges_are_in_its_parameter_descriptors(ros_context):
    from uav_synth.ros.generator_node import GeneratorNode

    node = ros_context.add(GeneratorNode(context=ros_context.context))
    (targets, speedup) = node.describe_parameters(['targets', 'speedup'])
    assert (targets.integer_range[0].from_value, targets.integer_range[0].to_value) == (1, 1000)
    assert speedup.floating_point_range[0].to_value == 1000.0
