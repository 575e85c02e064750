"""ROS 2 layer of uav_synth: message conversions and the generator node (``generator_config``,
``generator_playback``, ``static_transforms``, ``generator_node``).

The only place in uav_synth that imports rclpy or message packages.
"""
