# A student distilled from the default model's anti_uav expert: the recipe of
# config/experiments/train_presence_misses.yaml (the teachers' own), and a loss on futures
# drawn from the three teachers' mixtures (uav_predict/training/distill.py), so one network
# forecasts what the three-member ensemble does. Run from the project root (the teachers'
# paths are relative to it). Half the loss on the teachers' draws, half on the true future,
# 80 epochs. The `anti_uav` expert of uav_predict/models/lean. Measured in docs/RESULTS.md
# ("A distilled student").
# Every key is given, so the file keeps its meaning whatever the defaults are.
model:
  observed: 8            # T, observed points per window (paper)
  horizon: 12            # N, future steps predicted
  components: 3          # K Gaussian components per step (1 = the paper's model)
  embedding_size: 64     # paper
  hidden_size: 64        # LSTM hidden size (paper)
  head_size: 64
  residual: true         # predict a residual on a constant-velocity extrapolation
  baseline: kalman_cv    # kalman_cv (the recipe) | least_squares | last_two | none
  scale_floor_px: 0.5    # lower clip of the per-window median step length
  min_sigma: 0.01        # Cholesky diagonal floor, units of the window scale
  position_input: false  # also feed the offset from the image centre (needs image frames)
  presence_input: true   # 1 per detected frame, 0 per missed (filled) one
augment:                 # the label-artefact recipe (docs/TRAINING.md)
  enabled: true
  noise_sigma_px: [0.2, 3.0]   # per-window sigma, log-uniform; [1.5, 1.5] = the paper
  noise_correlation_frames: [0.5, 4.0]  # AR(1) label noise, correlation time in frames; [0, 0] = white
  noise_on_targets: false      # also add the label noise to the future points
  interpolation_fraction: 0.3  # windows replaced by linear interpolation between key frames
  keyframe_interval: [3, 10]   # frames between key frames
  jump_fraction: 0.3           # windows with a spike or a persistent step
  jump_px: [5.0, 250.0]
  jump_distribution: log_uniform   # uniform | log_uniform (heavy-tailed) magnitude between the bounds
  spike_probability: 0.5       # spike (one frame) vs persistent step
  artefacts_on_targets: true  # apply noise, interpolation and jumps to the future points too
  acceleration_noise_px: [0.0, 0.0]   # white image acceleration (random-walk velocity); off
  acceleration_noise_future_only: false   # apply it to the future points only
  velocity_noise_px: [0.0, 0.0]       # mean-reverting (Ornstein-Uhlenbeck) image velocity; off
  velocity_noise_tau_frames: [2.0, 10.0]  # its correlation time, frames
  label_style_fraction: 0.0    # windows given a label style instead of the recipe; off
  label_style_weights: [1.0, 1.0, 1.0, 1.0, 1.0]  # exact, rounded, held, fps_converted, slow
  rounding: centre_half_px      # rounded: half-pixel centres | corners (whole-pixel boxes)
  rounded_box_px: [2, 40]       # rounded with corners: square box size per window, px
  hold_probability: [0.15, 0.6]   # held: chance a label repeats the previous one
  hold_max_run_frames: null     # held: longest run of one label, frames; null = no cap
  duplicate_every_frames: [4, 8]  # fps_converted: frames between duplicates
  slow_median_step_px: [0.1, 2.0] # slow: median step of the window, log-uniform
  miss_fraction: 0.5           # windows given missed detections
  miss_rate: [0.0, 0.4]         # their per-window miss rate, uniform
  miss_burst_frames: [1.0, 10.0]  # mean frames per run of misses (Gilbert-Elliott), uniform
train:
  seed: 0
  stride: 5              # frames between window starts
  validation_fraction: 0.1   # of tracks (split by trajectory)
  batch_size: 1024
  epochs: 80
  learning_rate: 0.01    # Adam (paper)
  lr_decay: 0.95         # per epoch (paper)
  patience: 6           # early stopping on validation NLL
  gradient_clip: 1.0     # max global gradient norm
  adam_betas: [0.8, 0.999]   # beta1 0.8: 0.9 overshot the shrinking variances at lr 0.01
  num_threads: 1         # 2 threads were up to 15x slower on the shared, loaded 2-core box
distill:
  teachers: [uav_predict/models/default/seed0, uav_predict/models/default/seed1,
             uav_predict/models/default/seed2]
  samples: 4             # futures each teacher draws per window and batch
  weight: 0.5            # share of the loss on the teachers' draws (the rest: the truth)
