"""uav_common: the plumbing uav_synth and uav_predict share, and nothing of synthesis or
prediction: configuration loading (:mod:`.configuration`), errors (:mod:`.errors`), output
folders written atomically (:mod:`.files`), the command-line dispatcher (:mod:`.cli`), bag I/O
(:mod:`.bags`, with the mcap checksums of :mod:`.mcap_crc`), the PointCloud2 layouts of the
multi-target contract (:mod:`.cloud_layout`) and the ``main()`` of every ROS node
(:mod:`.ros.node_main`).

Everything outside ``uav_common.cli`` and ``uav_common.ros`` imports neither argparse,
matplotlib nor rclpy; ``uav_common.ros`` is the one place that imports rclpy.
"""
