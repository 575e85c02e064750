rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    uav_traj.sequences: '[{"name": "20190925_200320_1_8", "source": "20190925_200320_1_8.txt",
      "start_ns": 1600000000000000000, "frames": 39, "fps": 25.0, "sensor": "ir",
      "width_px": 640, "height_px": 512}, {"name": "20190926_144550_1_10", "source":
      "20190926_144550_1_10.txt", "start_ns": 1600000003560000000, "frames": 174,
      "fps": 25.0, "sensor": "ir", "width_px": 640, "height_px": 512}, {"name": "20190926_142435_1_9",
      "source": "20190926_142435_1_9.txt", "start_ns": 1600000012520000000, "frames":
      299, "fps": 25.0, "sensor": "ir", "width_px": 640, "height_px": 512}]'
  duration:
    nanoseconds: 24480000000
  files:
  - duration:
      nanoseconds: 24480000000
    message_count: 521
    path: anti_uav410_val_sample.mcap
    starting_time:
      nanoseconds_since_epoch: 1600000000000000000
  message_count: 521
  relative_file_paths:
  - anti_uav410_val_sample.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1600000000000000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 515
    topic_metadata:
      name: /uav/observation
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 10
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: geometry_msgs/msg/PointStamped
      type_description_hash: 
        RIHS01_4c0296af86e01e562e9e0405d138a01537247580076c58ea38d7923ac1045897
  - message_count: 3
    topic_metadata:
      name: /camera/camera_info
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: sensor_msgs/msg/CameraInfo
      type_description_hash: 
        RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275
  - message_count: 3
    topic_metadata:
      name: /uav/sequence
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 1
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: std_msgs/msg/String
      type_description_hash: 
        RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18
  version: 9
