# Default configuration of `uav-synth generate` (uav_synth.pipeline.SynthConfig): the shipped
# recipe, the synthesis the default model was trained on. Every value here equals the built-in
# default (a test checks it). Becker et al. 2021's own settings are config/paper/synth.yaml.
# Continuous far flights (20-150 m, 2-15 m/s), 20-60 fps, a camera per track drawn from
# static / sinusoid / tracking / ptz with weights 1 / 1 / 1 / 0.5.
# Ranges are [low, high] and drawn uniformly per trajectory. Unknown keys are rejected.
# Units: metres, seconds, degrees, pixels, frames per second.

camera:
  # Intrinsics preset: paper (1176x640, f 1240 px, principal point (579, 212)),
  # anti_uav_ir (640x512, f 800 px), anti_uav_eo (1920x1080, f 2100 px).
  # The Anti-UAV focal lengths are plausible guesses (no published calibration).
  sensor: paper
  # Explicit intrinsics instead of the preset (null = use `sensor`). Example:
  # intrinsics: {width_px: 640, height_px: 512, fx_px: 800.0, fy_px: 800.0,
  #              cx_px: 320.0, cy_px: 256.0, distortion: [k1, k2, p1, p2, k3]}
  intrinsics: null
  # Camera height above ground, m (paper: U(1, 2)).
  height_m: [1.0, 2.0]
  # Pitch of the optical axis up from horizontal, deg (paper: U(10, 20)).
  inclination_deg: [10.0, 20.0]
  # Heading of the optical axis about world z, deg. Only rotates world coordinates.
  heading_deg: [0.0, 360.0]
  # Frustum between these depths along the optical axis, m (paper: 10 and 30).
  near_m: 20.0
  far_m: 150.0
  # Waypoints are sampled at least this many pixels inside the image border.
  waypoint_margin_px: 0.0
  motion:
    # static (paper) | sinusoid (random pan/tilt sinusoids) | tracking (follows the target
    # with a first-order lag) | ptz (an operator re-centring the target in discrete slews) |
    # mixed (one of the four per track, weights `mixture`). The record stores the rotation of
    # every frame.
    mode: mixed
    # mixed: weights of static, sinusoid, tracking, ptz (three weights = ptz weight 0).
    mixture: [1.0, 1.0, 1.0, 0.5]
    # sinusoid: amplitude ranges of pan and tilt, deg, and period range, s.
    pan_amplitude_deg: [0.0, 5.0]
    tilt_amplitude_deg: [0.0, 3.0]
    period_s: [4.0, 20.0]
    # tracking: time constant range of the lag, s.
    tracking_lag_s: [0.2, 1.0]
    # ptz: the camera holds while the target is within the dead zone (angle off the optical
    # axis, deg), then slews towards it at the slew rate (deg/s, reached and left with a
    # first-order lag, s) until the offset is below recentre_fraction x dead zone.
    ptz_deadzone_deg: [1.0, 8.0]
    ptz_recentre_fraction: [0.1, 0.5]
    ptz_rate_deg_s: [2.0, 20.0]
    ptz_rate_lag_s: [0.05, 0.3]

trajectory:
  # Number of waypoints, inclusive (paper: 3-7).
  waypoints: [3, 7]
  # Constant speed for the segment-time allocation, m/s (paper: U(1, 8)).
  speed_mps: [2.0, 15.0]
  # Camera frame rate, fps (paper: U(10, 20); 20-60 is closer to real Anti-UAV pixel speeds).
  fps: [20.0, 60.0]
  # Boundary conditions at the first/last waypoint: rest (paper) | free (optimised) |
  # sampled (speed from boundary_speed_mps, direction near the first/last segment).
  start_velocity: rest
  end_velocity: rest
  boundary_speed_mps: [1.0, 8.0]
  # Continuous flights: a smooth random walk of continuous_waypoints waypoints; the first and
  # last segment are cut off so tracks start and end mid-flight (no rest/braking prior).
  continuous: true
  continuous_waypoints: [10, 30]
  # Random walk: distance between waypoints, m, and direction change per step (sigma), deg.
  walk_step_m: [10.0, 40.0]
  walk_turn_deg: 10.0
  # Log-normal sigma of a per-segment speed factor (0 = one speed for the flight; 0.2 gives
  # speed changes between segments of continuous flights).
  segment_speed_jitter: 0.1
  # Yaw: random walk over the waypoints with this step sigma, deg (min-acceleration yaw).
  yaw_step_deg: 45.0

checks:
  # Fewest and most frames of a kept track (8 observed + 12 future = 20).
  min_frames: 20
  max_frames: 4000
  # Largest image displacement between consecutive frames, px.
  max_step_px: 150.0
  # reject: any frame behind the camera or outside the image rejects the candidate;
  # longest_run: keep the longest run of consecutive visible frames instead.
  outside: longest_run
  # Reject flights whose kept part goes below this height, m (null = no ground check, as in
  # the paper; for low inclinations the lower frustum reaches under the ground at far depth).
  min_altitude_m: null

# plan: the planned minimum-snap trajectory is the flight (paper); pd: fly it with the
# PD-controlled quadrotor of uav_synth.flight (records then hold planned_points_world).
flight: plan
