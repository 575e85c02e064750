# train_tgt_k3_heavy.yaml plus the image position as a model input (model.position_input: the
# offset of every observed point from the image centre, in image widths). Measured in README
# "Results": better on Anti-UAV410 val and train and on held-out synthetic data, worse on the
# clean windows of the EO sequence; not the default.
model:
  components: 3
  position_input: true
augment:
  artefacts_on_targets: true
  jump_fraction: 0.3
  jump_px: [5.0, 250.0]
  jump_distribution: log_uniform
train:
  epochs: 30
  stride: 5
  patience: 6
