# synth_far_mixed.yaml plus the ptz camera (an operator re-centring the target in discrete
# slews): mixed cameras static / sinusoid / tracking / ptz with weights 1 / 1 / 1 / 1.
# Every key is given (an experiment of the sim2real study, see docs/RESULTS.md), so the
# file keeps its meaning whatever the defaults are.
camera:
  sensor: paper
  intrinsics: null
  height_m: [1.0, 2.0]
  inclination_deg: [10.0, 20.0]
  heading_deg: [0.0, 360.0]
  near_m: 20.0
  far_m: 150.0
  waypoint_margin_px: 0.0
  motion:
    mode: mixed
    mixture: [1.0, 1.0, 1.0, 1.0]
    pan_amplitude_deg: [0.0, 5.0]
    tilt_amplitude_deg: [0.0, 3.0]
    period_s: [4.0, 20.0]
    tracking_lag_s: [0.2, 1.0]
    ptz_deadzone_deg: [1.0, 8.0]
    ptz_recentre_fraction: [0.1, 0.5]
    ptz_rate_deg_s: [2.0, 20.0]
    ptz_rate_lag_s: [0.05, 0.3]
trajectory:
  waypoints: [3, 7]
  speed_mps: [2.0, 15.0]
  fps: [20.0, 60.0]
  start_velocity: rest
  end_velocity: rest
  boundary_speed_mps: [1.0, 8.0]
  continuous: true
  continuous_waypoints: [10, 30]
  walk_step_m: [10.0, 40.0]
  walk_turn_deg: 10.0
  segment_speed_jitter: 0.1
  yaw_step_deg: 45.0
checks:
  min_frames: 20
  max_frames: 4000
  max_step_px: 150.0
  outside: longest_run
  min_altitude_m: null
flight: plan
