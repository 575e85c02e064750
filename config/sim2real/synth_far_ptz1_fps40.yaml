# synth_far_ptz1.yaml at 20-40 fps (closer to the 25 fps of Anti-UAV; faster pixel motion).
camera:
  near_m: 20.0
  far_m: 150.0
  motion:
    mode: mixed
    mixture: [1.0, 1.0, 1.0, 1.0]
    ptz_deadzone_deg: [1.0, 8.0]
trajectory:
  fps: [20.0, 40.0]
  speed_mps: [2.0, 15.0]
  continuous: true
  walk_turn_deg: 10.0
  walk_step_m: [10.0, 40.0]
  segment_speed_jitter: 0.1
checks:
  outside: longest_run
  max_frames: 4000
