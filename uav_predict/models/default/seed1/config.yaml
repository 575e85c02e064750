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
augment:
  enabled: true
  noise_sigma_px:
  - 0.2
  - 3.0
  noise_on_targets: false
  artefacts_on_targets: true
  acceleration_noise_px:
  - 0.0
  - 0.0
  interpolation_fraction: 0.3
  keyframe_interval:
  - 3
  - 10
  jump_fraction: 0.2
  jump_px:
  - 5.0
  - 80.0
  spike_probability: 0.5
train:
  seed: 1
  stride: 5
  validation_fraction: 0.1
  batch_size: 1024
  epochs: 30
  learning_rate: 0.01
  lr_decay: 0.95
  patience: 6
  gradient_clip: 1.0
  adam_betas:
  - 0.8
  - 0.999
  num_threads: 1
seed: 1
data: d_default
command: 'uav-predict train --data d_default --out k3_seed1 --config /work/main/config/sim2real/train_tgt_k3.yaml
  --seed 1  # in: /work/main/.venv/bin/uav-predict train --data d_default --out k3_seed1
  --seed 1 --config /work/main/config/sim2real/train_tgt_k3.yaml'
resumed_by: []
windows:
  train: 282821
  validation: 31383
validation_fde_px_baselines:
  last_point: 22.067978832346466
  last_two: 28.452942374515477
  least_squares: 12.57100134845179
  kalman_cv: 14.335454866476287
torch_version: 2.13.0+cpu
