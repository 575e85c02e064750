"""ROS 2 layer of uav_synth: message conversions and the generator node.

The only place in uav_synth that imports rclpy or message packages.
"""
