# train_tgt_k3_heavy.yaml with temporally correlated label noise: the per-window noise (same
# sigma, 0.2-3 px) is an AR(1) process with a correlation time of 0.5-4 frames, on observed and
# future points (artefacts_on_targets). Real box centres drift off the target for a few frames
# and back: the residuals of a quadratic through 20 clean frames have a lag-1 correlation of 0.56
# on the EO labels and 0.29 on Anti-UAV410 val, against 0.09 with white noise.
model:
  components: 3
augment:
  artefacts_on_targets: true
  noise_correlation_frames: [0.5, 4.0]
  jump_fraction: 0.3
  jump_px: [5.0, 250.0]
  jump_distribution: log_uniform
train:
  epochs: 30
  stride: 5
  patience: 6
