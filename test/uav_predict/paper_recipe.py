"""The paper recipe (config/paper/train.yaml, Becker et al.'s settings), for the tests
whose rates and sizes are stated in it: the fields in which it differs from the shipped
defaults (config/defaults/train.yaml), per section, and configs built on it."""

from __future__ import annotations

from typing import Any

from uav_predict.data.augment import AugmentConfig

PAPER_MODEL: dict[str, Any] = {'components': 1}
PAPER_AUGMENT: dict[str, Any] = {'noise_correlation_frames': (0.0, 0.0), 'jump_fraction': 0.2,
                                 'jump_px': (5.0, 80.0), 'jump_distribution': 'uniform',
                                 'artefacts_on_targets': False}
PAPER_TRAIN: dict[str, Any] = {'stride': 2, 'epochs': 100, 'patience': 10}


def paper_augment(**changes: Any) -> AugmentConfig:
    """The paper recipe's augmentation with ``changes``."""
    return AugmentConfig(**{**PAPER_AUGMENT, **changes})
