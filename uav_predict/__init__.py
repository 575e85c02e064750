"""uav_predict: online UAV motion prediction in image space.

The core (everything outside ``uav_predict.ros``) depends on numpy, torch, filterpy and
rosbags; ``uav_predict.ros`` is the one place that imports rclpy or message packages.
"""

__version__ = '0.1.0'
