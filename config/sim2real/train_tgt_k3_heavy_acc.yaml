# train_tgt_k3_heavy.yaml plus a white image acceleration (camera jitter, gusts) on whole windows.
model:
  components: 3
augment:
  artefacts_on_targets: true
  jump_fraction: 0.3
  jump_px: [5.0, 250.0]
  jump_distribution: log_uniform
  acceleration_noise_px: [0.02, 0.5]
train:
  epochs: 30
  stride: 5
  patience: 6
