# synth_far_mixed.yaml plus the ptz camera (an operator re-centring the target in discrete
# slews): mixed cameras static / sinusoid / tracking / ptz with weights 1 / 1 / 1 / 0.5.
camera:
  near_m: 20.0
  far_m: 150.0
  motion:
    mode: mixed
    mixture: [1.0, 1.0, 1.0, 0.5]
    ptz_deadzone_deg: [1.0, 8.0]
trajectory:
  fps: [20.0, 60.0]
  speed_mps: [2.0, 15.0]
  continuous: true
  walk_turn_deg: 10.0
  walk_step_m: [10.0, 40.0]
  segment_speed_jitter: 0.1
checks:
  outside: longest_run
  max_frames: 4000
