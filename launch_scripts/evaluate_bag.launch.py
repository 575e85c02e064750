# ruff: noqa: N999  (ros2 launch finds launch files by the .launch.py suffix)
"""Bag evaluation graph: the evaluator replays a bag into the predictor and scores it.

``ros2 launch uav_predict evaluate_bag.launch.py bag:=<bag folder> output_dir:=<folder>``
(``overwrite:=true`` replaces an earlier evaluation's output there). The launch ends when
the evaluator exits (after writing metrics.csv / metrics.md).
Without ros2cli: ``uav-launch evaluate_bag bag:=<bag folder>`` (launch_scripts/launcher.py).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _config(name: str) -> str:
    return os.path.join(get_package_share_directory('uav_predict'), 'config', name)


def generate_launch_description() -> LaunchDescription:
    predictor = Node(package='uav_predict', executable='predictor', name='predictor',
                     parameters=[LaunchConfiguration('predictor_params')], output='screen')
    evaluator = Node(package='uav_predict', executable='evaluator', name='evaluator',
                     parameters=[LaunchConfiguration('evaluator_params'),
                                 {'bag': LaunchConfiguration('bag'),
                                  'output_dir': LaunchConfiguration('output_dir'),
                                  'overwrite': LaunchConfiguration('overwrite')}],
                     output='screen')
    return LaunchDescription([
        DeclareLaunchArgument('bag', description='rosbag2 folder to replay'),
        DeclareLaunchArgument('output_dir', default_value='evaluation_live',
                              description='folder for metrics.csv, metrics.md, missing.csv'),
        DeclareLaunchArgument('overwrite', default_value='false', choices=['true', 'false'],
                              description='replace an earlier evaluation in output_dir'),
        DeclareLaunchArgument('predictor_params', default_value=_config('predictor.yaml'),
                              description='parameter YAML of the predictor'),
        DeclareLaunchArgument('evaluator_params', default_value=_config('evaluator.yaml'),
                              description='parameter YAML of the evaluator'),
        predictor,
        evaluator,
        RegisterEventHandler(OnProcessExit(target_action=evaluator,
                                           on_exit=[EmitEvent(event=Shutdown(
                                               reason='evaluation finished'))])),
    ])
