"""Launch files of uav-traj (``*.launch.py`` for ros2 launch) and ``uav-launch``, which runs
the same node graphs on a machine without ros2cli (see :mod:`launch_scripts.launcher`)."""
