# train_tgt_k3_heavy.yaml plus a mean-reverting (Ornstein-Uhlenbeck) image velocity on whole
# windows: 0.2-2 px/frame, correlation time 2-10 frames (disturbances that do not last).
# Measured in README "Results": better on Anti-UAV410 val, worse on the EO sequence, on
# held-out synthetic data and in 2-sigma coverage; not the default.
model:
  components: 3
augment:
  artefacts_on_targets: true
  jump_fraction: 0.3
  jump_px: [5.0, 250.0]
  jump_distribution: log_uniform
  velocity_noise_px: [0.2, 2.0]
  velocity_noise_tau_frames: [2.0, 10.0]
train:
  epochs: 30
  stride: 5
  patience: 6
