# Parameters of the generator node (uav_synth.ros.generator_node, `ros2 run uav_synth
# generator --ros-args --params-file config/generator.yaml`). Node values equal the built-in
# defaults (GeneratorNodeConfig). Every field of uav_synth.pipeline.SynthConfig is also a
# parameter with the same nesting as config/defaults/synth.yaml (camera.*, trajectory.*,
# checks.*, flight); only a few are repeated here, with their default values (the shipped
# recipe; config/paper/synth.yaml holds the paper's values, e.g. near_m 10, far_m 30,
# fps [10, 20], speed_mps [1, 8], camera.motion.mode static).
generator:
  ros__parameters:
    seed: 0
    # Trajectories per target; 0 = forever (the node exits after `count`).
    count: 0
    # Targets at once: 1 -> /uav/..., n > 1 -> /uav0/... /uav<n-1>/... (own camera each).
    targets: 1
    # Publish at speedup x the trajectory's frame rate (stamps stay on the camera timeline).
    speedup: 1.0
    namespace: /uav
    world_frame: world
    camera_frame: camera_optical
    max_rejections: 1000
    # UAVs at once in ONE camera (shared pose and frame rate; needs targets: 1 and a static
    # camera): 1 -> /uav/..., n > 1 -> /uav0/... /uav<n-1>/...
    uavs: 1
    # per_topic: <ns>/observation per UAV; multi_target: one detection PointCloud2 per frame
    # on detections_topic (id = candidate index), camera info beside it.
    output: per_topic
    detections_topic: /camera/detections
    camera:
      sensor: paper
      near_m: 20.0
      far_m: 150.0
    trajectory:
      fps: [20.0, 60.0]
      speed_mps: [2.0, 15.0]
