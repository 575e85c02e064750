augment:
  artefacts_on_targets: true
  acceleration_noise_px: [0.02, 0.5]
train:
  epochs: 30
  stride: 5
  patience: 6
