trajectory:
  fps: [20.0, 60.0]
  continuous: true
  walk_turn_deg: 10.0
  walk_step_m: [5.0, 15.0]
  segment_speed_jitter: 0.1
checks:
  outside: longest_run
