# ruff: noqa: N999  (ros2 launch finds launch files by the .launch.py suffix)
"""Synthetic graph: the generator publishes minimum-snap tracks, the predictor predicts them.

``ros2 launch uav_predict synthetic.launch.py`` (or ``uav_synth``; both packages install it).
Without ros2cli: ``uav-launch synthetic`` runs the same graph (launch_scripts/launcher.py).
Parameters come from ``share/<package>/config/<node>.yaml``.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _config(package: str, name: str) -> str:
    return os.path.join(get_package_share_directory(package), 'config', name)


def generate_launch_description() -> LaunchDescription:
    generator_params = LaunchConfiguration('generator_params')
    predictor_params = LaunchConfiguration('predictor_params')
    return LaunchDescription([
        DeclareLaunchArgument('generator_params',
                              default_value=_config('uav_synth', 'generator.yaml'),
                              description='parameter YAML of the generator'),
        DeclareLaunchArgument('predictor_params',
                              default_value=_config('uav_predict', 'predictor.yaml'),
                              description='parameter YAML of the predictor'),
        Node(package='uav_synth', executable='generator', name='generator',
             parameters=[generator_params], output='screen'),
        Node(package='uav_predict', executable='predictor', name='predictor',
             parameters=[predictor_params], output='screen'),
    ])
