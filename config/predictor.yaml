# Parameters of the predictor node (uav_predict.ros.predictor_node, `ros2 run uav_predict
# predictor --ros-args --params-file config/predictor.yaml`). Every value equals the built-in
# default (PredictorNodeConfig / TrackerConfig); topics and message layout: docs/ROS_INTERFACE.md.
# Read-only after start: observation_topics, detection_topics, reliability, depth, model_dir,
# use_model, horizon, torch_threads, batch_window_s, executor, camera_info_topics,
# image_width_px, image_height_px, max_pending, idle_timeout_s, diagnostics_period_s.
# The others can be changed at run time (validated). Every number has a range, refused outside
# (docs/ROS_INTERFACE.md, "Parameter ranges"; `ros2 param describe` shows it).
predictor:
  ros__parameters:
    # One target per topic; predictions go to <topic>/prediction{,/markers,/path}.
    # [] (-p "observation_topics:=[]") for none, when detection_topics are given.
    observation_topics: ['/uav/observation']
    # Multi-target PointCloud2 topics (one cloud per camera frame, fields id, u, v); each
    # cloud is answered on <topic>/predictions (one cloud, every track) and, rate-limited,
    # <topic>/predictions/markers (one MarkerArray, ns <topic>#<id> per track).
    detection_topics: []
    # Input QoS: reliable (bag-replay evaluation needs every message) or best_effort.
    reliability: reliable
    depth: 50
    # Model folder or checkpoint; '' = the shipped uav_predict/models/default (if any).
    # Missing or broken model: the Kalman filter predicts every track (logged).
    model_dir: ''
    use_model: true
    # Steps predicted when no model is loaded (a model fixes its own horizon).
    horizon: 12
    torch_threads: 1
    # 0: predict as soon as the executor has taken every ready observation (no added
    # latency); > 0: also wait this long to batch jittered inputs into one model call.
    batch_window_s: 0.0
    # events (rclpy.experimental.EventsExecutor: C++, ~20x lower latency at 100 tracks; batches
    # with a window of at least 0.5 ms) or single_threaded (rclpy's Python executor).
    executor: events
    publish_markers: true
    # true: an ellipse per mixture component and step (K times the cost); false: one per step,
    # the moment-matched Gaussian of the whole mixture.
    marker_components: false
    publish_path: true
    # RViz: the image plane is drawn in the camera optical frame at this scale.
    m_per_px: 0.001
    ellipse_segments: 24
    marker_lifetime_s: 0.5
    # Markers and path for every n-th prediction per topic only (they cost ~10x the cloud).
    rviz_every_n: 1
    # Share of wall time markers and path may take (1 = no limit). They go out after all clouds,
    # the longest-waiting topic first; the rest wait for their topic's next prediction. Keeps
    # RViz from delaying predictions when many tracks are live.
    rviz_max_load: 0.15
    # Only for a model that uses the image position (model.position_input): the CameraInfo
    # topics giving each camera's principal point and width (per header.frame_id), and a
    # default image size for cameras without one (0 = none: such tracks use the Kalman filter).
    camera_info_topics: ['/camera/camera_info']
    image_width_px: 0
    image_height_px: 0
    # Observations that may wait for their prediction; when the node falls behind, the oldest
    # are shed (counted, logged every 5 s and in the shutdown line), so memory stays bounded
    # and what is predicted stays recent. Malformed messages (stamps) are dropped the same way.
    max_pending: 1000
    # Wall time without any message after which an input topic's tracks are evicted (frees
    # the memory of a topic that went silent; 0 = never), seconds.
    idle_timeout_s: 5.0
    # Period of the diagnostic_msgs/DiagnosticArray on /diagnostics (0 = none), seconds.
    diagnostics_period_s: 1.0
    tracker:
      # A stamp later than the previous one by more than this starts a new track, seconds.
      max_gap_s: 0.25
      # Points kept per track (raised to what the model needs).
      history: 8
      # Weight each model forecast against the Kalman filter's by how both did on the track
      # and its camera so far, and recalibrate the covariances (uav_predict.self_scoring).
      self_scoring: true
      # A multi-target track this far (stamp time, at least max_gap_s) behind its topic's
      # newest frame is evicted, seconds.
      track_timeout_s: 1.0
      # Most live tracks; a new track beyond is refused (counted, logged).
      max_tracks: 1000
      # A missed detection (NaN, or an id absent from its frame) coasts the track, with a
      # forecast marked by its coast count, for up to this many frames in a row (0: a miss
      # ends the track).
      max_coast_frames: 12
      # Most Gaussians per step of each answered forecast: a larger mixture (the model's
      # ensemble and the filter) is reduced by moment-preserving merging (Runnalls'; each
      # step's mean and covariance are kept); 0 (default): the full mixture. 3 gives a
      # quarter of the bytes but makes the frame ~1.5-1.7x slower at 100 tracks.
      answer_components: 0
