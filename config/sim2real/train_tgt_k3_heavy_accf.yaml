# train_tgt_k3_heavy.yaml plus a white image acceleration on the future points only
# (0.01-0.2 px/frame^2, starting from rest at the last observed frame): the observed track
# stays as planned, and the predicted spread learns that real futures drift from the plan
# (the calibration curve of the heavy-jump models sagged between 30 and 80 %).
model:
  components: 3
augment:
  artefacts_on_targets: true
  jump_fraction: 0.3
  jump_px: [5.0, 250.0]
  jump_distribution: log_uniform
  acceleration_noise_px: [0.01, 0.2]
  acceleration_noise_future_only: true
train:
  epochs: 30
  stride: 5
  patience: 6
