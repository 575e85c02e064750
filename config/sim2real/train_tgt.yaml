augment:
  artefacts_on_targets: true
train:
  epochs: 30
  stride: 5
  patience: 6
