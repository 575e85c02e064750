# train_tgt_k3_heavy_corr.yaml plus label styles (#14): 40 % of the windows get exact, rounded
# (half-pixel grid), held (15-60 % repeated labels), fps-converted (a duplicate every 4-8
# frames) or slow (median step 0.1-2 px) labels instead of noise, interpolation and jumps,
# on observed and future points, so that the model must read the label style from the window.
model:
  components: 3
augment:
  artefacts_on_targets: true
  noise_correlation_frames: [0.5, 4.0]
  jump_fraction: 0.3
  jump_px: [5.0, 250.0]
  jump_distribution: log_uniform
  label_style_fraction: 0.4
train:
  epochs: 30
  stride: 5
  patience: 6
