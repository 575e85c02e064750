# Equal-weight mixture of three LSTM-MDNs trained with seeds 0, 1, 2 (see README.md)
members: [seed0, seed1, seed2]
