# Equal-weight mixture of three LSTM-MDNs trained with seeds 0, 1, 2 on synth_far_ptz05 data with train_tgt_k3_heavy_corr (see README.md)
members: [seed0, seed1, seed2]
