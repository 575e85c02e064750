train:
  epochs: 30
  stride: 5
  patience: 6
