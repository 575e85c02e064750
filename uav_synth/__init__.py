"""uav_synth: synthetic UAV trajectories in image space (minimum-snap flights seen by a camera).

The core (everything outside ``uav_synth.ros``) depends on numpy, scipy and qpsolvers only;
``uav_synth.ros`` is the one place that imports rclpy or message packages.
"""

__version__ = '0.1.0'
