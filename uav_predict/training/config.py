"""The configuration of a training run: optimisation settings (:class:`TrainConfig`) and the
whole run (:class:`RunConfig`: the ``model``, ``augment`` and ``train`` sections of a YAML
file), loaded and validated by :mod:`uav_common.configuration`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from uav_common.configuration import from_mapping, load_yaml, require, to_mapping
from uav_common.limits import SEED_MAX
from uav_predict.data.augment import AugmentConfig
from uav_predict.model import ModelConfig
from uav_predict.training.distill import DistillConfig


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings (defaults: the shipped recipe, config/defaults/train.yaml; the
    paper's run is config/paper/train.yaml: stride 2, 100 epochs, patience 10).

    Attributes:
        seed: Seeds the split, the initial weights, augmentation and shuffling
            (``0 .. 2**63 - 1``).
        stride: Frames between the starts of consecutive windows of a track.
        validation_fraction: Fraction of tracks (not windows) held out for validation.
        batch_size: Windows per optimiser step.
        epochs: Maximum number of epochs.
        learning_rate: Adam's initial learning rate (the paper: 0.01).
        lr_decay: Learning-rate factor per epoch (the paper: 0.95).
        patience: Stop after this many epochs without a better validation NLL.
        gradient_clip: Maximum global gradient norm.
        adam_betas: Adam's ``(beta1, beta2)``. beta1 = 0.8 rather than 0.9: with a learned
            covariance, heavy momentum overshot the shrinking variances at lr 0.01 and the
            NLL spiked (measured on small constant-velocity sets); 0.8 was stable there.
        num_threads: ``torch.set_num_threads`` for the run. 1 by default: on the shared
            2-core machine two threads made a training step up to 15x slower under load from
            other processes (benchmarks/bench_train.py); try 2 on an idle machine.
    """

    seed: int = 0
    stride: int = 5
    validation_fraction: float = 0.1
    batch_size: int = 1024
    epochs: int = 30
    learning_rate: float = 0.01
    lr_decay: float = 0.95
    patience: int = 6
    gradient_clip: float = 1.0
    adam_betas: tuple[float, float] = (0.8, 0.999)
    num_threads: int = 1

    def __post_init__(self) -> None:
        for name, low in (('seed', 0), ('stride', 1), ('batch_size', 1), ('epochs', 1),
                          ('patience', 1), ('num_threads', 1)):
            value = getattr(self, name)
            require(isinstance(value, int) and not isinstance(value, bool) and value >= low,
                    name, value, f'an integer >= {low}')
        require(self.seed <= SEED_MAX, 'seed', self.seed, f'an integer from 0 to {SEED_MAX}')
        require(0.0 < self.validation_fraction < 1.0, 'validation_fraction',
                self.validation_fraction, 'a fraction strictly between 0 and 1')
        require(math.isfinite(self.learning_rate) and self.learning_rate > 0, 'learning_rate',
                self.learning_rate, 'positive')
        require(0.0 < self.lr_decay <= 1.0, 'lr_decay', self.lr_decay, 'in (0, 1]')
        require(math.isfinite(self.gradient_clip) and self.gradient_clip > 0, 'gradient_clip',
                self.gradient_clip, 'positive')
        require(isinstance(self.adam_betas, tuple) and len(self.adam_betas) == 2
                and all(0.0 <= b < 1.0 for b in self.adam_betas), 'adam_betas',
                self.adam_betas, 'a pair of numbers in [0, 1)')


@dataclass(frozen=True)
class RunConfig:
    """Everything a training run is made of (the YAML file's ``model``/``augment``/``train``
    and, for a student, ``distill``); the defaults are config/defaults/train.yaml, every key
    of which equals them."""

    model: ModelConfig = field(default_factory=ModelConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    distill: DistillConfig = field(default_factory=DistillConfig)


def load_run_config(path: str | Path | None) -> RunConfig:
    """The run config from a YAML file (sections ``model``, ``augment``, ``train``,
    ``distill``)."""
    if path is None:
        return RunConfig()
    return load_yaml(RunConfig, path)


def with_overrides(config: RunConfig, *, seed: int | None = None,
                   epochs: int | None = None) -> RunConfig:
    """``config`` with ``train.seed`` and ``train.epochs`` replaced where given (validated).

    Raises:
        ConfigError: On an invalid seed or epoch count.
    """
    overrides = {k: v for k, v in (('seed', seed), ('epochs', epochs)) if v is not None}
    if not overrides:
        return config
    train_config = from_mapping(TrainConfig, {**to_mapping(config.train), **overrides},
                                where='train')
    return dataclasses.replace(config, train=train_config)
