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
  presence_input: true
augment:
  enabled: true
  noise_sigma_px:
  - 0.2
  - 3.0
  noise_correlation_frames:
  - 0.5
  - 4.0
  noise_on_targets: false
  artefacts_on_targets: true
  acceleration_noise_px:
  - 0.0
  - 0.0
  acceleration_noise_future_only: false
  velocity_noise_px:
  - 0.0
  - 0.0
  velocity_noise_tau_frames:
  - 2.0
  - 10.0
  interpolation_fraction: 0.3
  keyframe_interval:
  - 3
  - 10
  jump_fraction: 0.3
  jump_px:
  - 5.0
  - 250.0
  jump_distribution: log_uniform
  spike_probability: 0.5
  label_style_fraction: 0.0
  label_style_weights:
  - 1.0
  - 1.0
  - 1.0
  - 1.0
  - 1.0
  rounding: centre_half_px
  rounded_box_px:
  - 2
  - 40
  hold_probability:
  - 0.15
  - 0.6
  hold_max_run_frames: null
  duplicate_every_frames:
  - 4
  - 8
  slow_median_step_px:
  - 0.1
  - 2.0
  miss_fraction: 0.5
  miss_rate:
  - 0.0
  - 0.4
  miss_burst_frames:
  - 1.0
  - 10.0
train:
  seed: 0
  stride: 5
  validation_fraction: 0.1
  batch_size: 1024
  epochs: 80
  learning_rate: 0.01
  lr_decay: 0.95
  patience: 6
  gradient_clip: 1.0
  adam_betas:
  - 0.8
  - 0.999
  num_threads: 1
distill:
  teachers:
  - uav_predict/models/default/seed0
  - uav_predict/models/default/seed1
  - uav_predict/models/default/seed2
  samples: 4
  weight: 0.5
seed: 0
data: out/synth
command: uav-predict train --data out/synth --out w05 --config train_distilled_w05.yaml
  --seed 0
resumed_by:
- uav-predict train --data out/synth --out w05_e50 --config train_distilled_w05.yaml
  --seed 0 --epochs 50 --resume
- uav-predict train --data out/synth --out w05_e80 --config train_distilled_w05.yaml
  --seed 0 --epochs 80 --resume
windows:
  train: 285456
  validation: 28192
validation_fde_px_baselines:
  last_point: 25.876072753924493
  last_two: 34.25143950543374
  least_squares: 21.60052841942546
  kalman_cv: 22.953639026430437
torch_version: 2.13.0+cpu
