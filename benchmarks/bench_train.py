"""Benchmark: RNN-MDN training throughput and predictor latency, next to baselines in the same run.

Prints
* windows/s of our training step (embedding + LSTM + MDN head, NLL via ``log_prob``, gradient
  clipping, Adam), for K = 1 (the paper's model) and K = 3 (a member of the default model),
  against a plain torch LSTM of the same size with an MSE head, same batch;
* windows/s of a whole epoch (per-epoch augmentation + encoding + all steps), the figure
  the >= 30,000 windows/s target refers to;
* single-call latency of :class:`RnnMdnPredictor.predict` for 1 and 100 tracks, with
  ``torch.set_num_threads(1)`` and with the run's thread count, and of an ensemble shaped like
  the committed default model (three K = 3 members), one member after another, the previous
  dispatch (the fused network :class:`uav_predict.ensemble_network.FusedMdnLstm` for batches
  of up to ``FUSED_MAX_TRACKS`` tracks) and the stacked members
  (:class:`uav_predict.ensemble_network.StackedMdnLstm`, the default); the committed model
  itself:
  ``benchmarks/bench_inference.py``.

The machine is shared: the load average is printed too, and only ratios measured in the same
run are comparable. Runs in a few seconds: ``.venv/bin/python benchmarks/bench_train.py``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch
from torch import nn

from uav_predict.data.augment import AugmentConfig, augment_windows
from uav_predict.data.windows import cut_training_windows
from uav_predict.model import MdnLstm, ModelConfig, nll
from uav_predict.predictors.rnn_mdn import EnsemblePredictor, RnnMdnPredictor
from uav_predict.training.loop import EncodedWindows, encode_windows


def smooth_tracks(rng: np.random.Generator, count: int, length: int) -> list[np.ndarray]:
    """``[length, 2]`` px tracks with smoothly varying velocity (1-8 px/frame)."""
    tracks = []
    for _ in range(count):
        velocity = rng.normal(0, 3, 2) + np.cumsum(rng.normal(0, 0.05, (length, 2)), axis=0)
        tracks.append(rng.uniform(200, 900, 2) + np.cumsum(velocity, axis=0))
    return tracks


class PlainLstm(nn.Module):
    """The reference: the same embedding and LSTM, a linear head, MSE on the means only."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.embedding = nn.Sequential(nn.Linear(4, config.embedding_size), nn.ReLU())
        self.lstm = nn.LSTM(config.embedding_size, config.hidden_size, batch_first=True)
        self.head = nn.Linear(config.hidden_size, config.horizon * 2)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        _, (h, _) = self.lstm(self.embedding(features))
        return self.head(h[-1]).view(features.shape[0], -1, 2)


def time_steps(steps: dict[str, Callable[[torch.Tensor], None]], count: int, batch: int,
               seconds: float, rounds: int = 4) -> dict[str, float]:
    """Best windows per second of each ``step(index)`` over random batches.

    The steps take turns in ``rounds`` short rounds, so that load from other processes on the
    shared machine hits them alike; the best round of each is reported.
    """
    generator = torch.Generator().manual_seed(0)
    best = dict.fromkeys(steps, 0.0)
    for step in steps.values():  # warm-up
        for _ in range(3):
            step(torch.randint(count, (batch,), generator=generator))
    for _ in range(rounds):
        for name, step in steps.items():
            done, started = 0, time.perf_counter()
            while time.perf_counter() - started < seconds / rounds:
                step(torch.randint(count, (batch,), generator=generator))
                done += batch
            best[name] = max(best[name], done / (time.perf_counter() - started))
    return best


def latency_ms(predictor: RnnMdnPredictor | EnsemblePredictor, observed: np.ndarray,
               calls: int) -> float:
    """Median wall-clock milliseconds of one ``predict`` call."""
    for _ in range(10):
        predictor.predict(observed)
    samples = []
    for _ in range(calls):
        started = time.perf_counter()
        predictor.predict(observed)
        samples.append(time.perf_counter() - started)
    return 1e3 * statistics.median(samples)


def mdn_step(model: MdnLstm, data: EncodedWindows) -> Callable[[torch.Tensor], None]:
    """One training step of ``model``, as in :func:`uav_predict.training.loop._train_epoch`."""
    optimizer = torch.optim.Adam(model.parameters(), lr=0.01, betas=(0.8, 0.999))

    def step(index: torch.Tensor) -> None:
        loss = nll(model(data.features[index]), data.targets[index])
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimizer.step()

    return step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--batch', type=int, default=1024)
    parser.add_argument('--threads', type=int, default=1)
    parser.add_argument('--seconds', type=float, default=2.0, help='per throughput figure')
    parser.add_argument('--components', type=lambda text: [int(k) for k in text.split(',')],
                        default=[1, 3], help="mixture sizes K to time (1: the paper's model, "
                        "3: the default model's members; default 1,3)")
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    windows = cut_training_windows(smooth_tracks(rng, 300, 120), 8, 12, stride=1)
    W = len(windows)
    config = ModelConfig()
    print(f'load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; '
          f'torch {torch.__version__}, {args.threads} thread(s), batch {args.batch}, '
          f'{W} windows')

    started = time.perf_counter()
    observed, future = augment_windows(windows.observed_px, windows.future_px, rng,
                                       AugmentConfig())
    data = encode_windows(observed, future, config.scale_floor_px)
    prepare_s = time.perf_counter() - started

    plain = PlainLstm(config)
    plain_optimizer = torch.optim.Adam(plain.parameters(), lr=0.01)

    def plain_step(index: torch.Tensor) -> None:
        loss = nn.functional.mse_loss(plain(data.features[index]), data.targets[index])
        plain_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        plain_optimizer.step()

    steps: dict[str, Callable[[torch.Tensor], None]] = {'plain': plain_step}
    models: dict[int, MdnLstm] = {}
    for components in args.components:
        torch.manual_seed(0)
        models[components] = MdnLstm(dataclasses.replace(config, components=components))
        steps[f'K={components}'] = mdn_step(models[components], data)
    rates = time_steps(steps, W, args.batch, args.seconds)
    plain_rate = rates.pop('plain')
    print(f'training step, plain LSTM + MSE head : {plain_rate:9.0f} windows/s  (baseline)')
    for name, rate in rates.items():
        epoch_rate = W / (prepare_s + W / rate)
        print(f'training step, RNN-MDN {name} (NLL, clip): {rate:9.0f} windows/s  '
              f'({rate / plain_rate:.2f} x baseline); whole epoch {epoch_rate:9.0f} windows/s '
              f'(target >= 30000)')
    print(f'augment + encode all windows         : {W / prepare_s:9.0f} windows/s')

    model = models[args.components[0]]
    model.eval()
    tracks = windows.observed_px
    for threads in sorted({1, 2, args.threads}):
        predictor = RnnMdnPredictor(model, num_threads=threads)
        one = latency_ms(predictor, tracks[:1], 300)
        hundred = latency_ms(predictor, tracks[:100], 300)
        print(f'predict latency, {threads} thread(s): 1 track {one:.3f} ms, '
              f'100 tracks {hundred:.3f} ms (target < 1 ms)')
    # The shape of the default model's anti_uav expert: an ensemble of three K = 3 members.
    torch.manual_seed(0)
    members = [RnnMdnPredictor(MdnLstm(dataclasses.replace(config, components=3)),
                               num_threads=1) for _ in range(3)]
    for label, ensemble in (
            ('one member after another', EnsemblePredictor(members, fuse_max_tracks=0,
                                                           lean=False)),
            ('previous dispatch (fused up to 32)', EnsemblePredictor(members, lean=False)),
            ('stacked (the default)', EnsemblePredictor(members))):
        print(f'predict latency, default model shape (3 members x K=3), 1 thread, {label}: '
              + ', '.join(f'{n} track(s) {latency_ms(ensemble, tracks[:n], 300):.3f} ms'
                          for n in (1, 10, 30, 100)))
    torch.set_num_threads(args.threads)


if __name__ == '__main__':
    main()
