"""ROS 2 helpers shared by the project's nodes (the only place in uav_common that imports
rclpy)."""
