# train_tgt_k3_heavy.yaml plus a white image acceleration on the future points only
# (0.01-0.2 px/frame^2, starting from rest at the last observed frame): the observed track
# stays as planned, and the predicted spread learns that real futures drift from the plan
# (the calibration curve of the heavy-jump models sagged between 30 and 80 %).
# Every key is given (an experiment of the sim2real study, see docs/RESULTS.md), so the
# file keeps its meaning whatever the defaults are.
model:
  observed: 8
  horizon: 12
  components: 3
  embedding_size: 64
  hidden_size: 64
  head_size: 64
  residual: true
  baseline: kalman_cv
  scale_floor_px: 0.5
  min_sigma: 0.01
  position_input: false
  presence_input: false
augment:
  enabled: true
  noise_sigma_px: [0.2, 3.0]
  noise_correlation_frames: [0.0, 0.0]
  noise_on_targets: false
  artefacts_on_targets: true
  acceleration_noise_px: [0.01, 0.2]
  acceleration_noise_future_only: true
  velocity_noise_px: [0.0, 0.0]
  velocity_noise_tau_frames: [2.0, 10.0]
  interpolation_fraction: 0.3
  keyframe_interval: [3, 10]
  jump_fraction: 0.3
  jump_px: [5.0, 250.0]
  jump_distribution: log_uniform
  spike_probability: 0.5
  label_style_fraction: 0.0
  label_style_weights: [1.0, 1.0, 1.0, 1.0, 1.0]
  hold_probability: [0.15, 0.6]
  duplicate_every_frames: [4, 8]
  slow_median_step_px: [0.1, 2.0]
  miss_fraction: 0.0
train:
  seed: 0
  stride: 5
  validation_fraction: 0.1
  batch_size: 1024
  epochs: 30
  learning_rate: 0.01
  lr_decay: 0.95
  patience: 6
  gradient_clip: 1.0
  adam_betas: [0.8, 0.999]
  num_threads: 1
