"""uav_common: the plumbing uav_synth and uav_predict share, and nothing of synthesis or
prediction: configuration loading (:mod:`.configuration`), errors (:mod:`.errors`), output
folders written atomically (:mod:`.files`), the command-line dispatcher (:mod:`.cli`), bag I/O
(:mod:`.bags`, with the mcap checksums of :mod:`.mcap_crc`), the PointCloud2 layouts of the
multi-target contract (:mod:`.cloud_layout`), camera intrinsics and the real sensors' presets
(:mod:`.sensors`), worker processes that die with their parent (:mod:`.processes`), the
loopback DDS environment (:mod:`.dds_env`, no ROS import), and for the nodes the ``main()``
(:mod:`.ros.node_main`), stamps and headers (:mod:`.ros.messages`) and config dataclasses as
ROS parameters (:mod:`.ros.parameters`).

Everything outside ``uav_common.cli`` and ``uav_common.ros`` imports neither argparse,
matplotlib nor rclpy; ``uav_common.ros`` is the one place that imports rclpy.
"""
