"""ROS 2 layer of uav_predict: message conversions and the predictor node.

The only place in uav_predict that imports rclpy or message packages.
"""
