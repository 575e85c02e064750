# train_tgt_k3.yaml with heavy-tailed label jumps: 30% of windows, magnitude log-uniform
# 5-250 px (Anti-UAV410 val labels: the largest second difference of a window with a jump has
# a median of 33 px, and 5% of those windows exceed 150 px).
model:
  components: 3
augment:
  artefacts_on_targets: true
  jump_fraction: 0.3
  jump_px: [5.0, 250.0]
  jump_distribution: log_uniform
train:
  epochs: 30
  stride: 5
  patience: 6
