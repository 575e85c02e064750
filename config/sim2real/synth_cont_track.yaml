camera:
  motion:
    mode: tracking
trajectory:
  fps: [20.0, 60.0]
  continuous: true
  segment_speed_jitter: 0.2
checks:
  outside: longest_run
