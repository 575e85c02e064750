"""Resuming a training run: what ``last.pt`` holds besides the weights (optimiser, scheduler,
RNG states, history, best epoch, data fingerprint), how it is written after every epoch, and
the checks that a resume continues the same run (same config up to ``train.epochs``, same
tracks), so that it ends exactly where an uninterrupted run would.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uav_common.configuration import to_mapping
from uav_common.errors import ConfigError
from uav_predict.checkpoint import save_checkpoint
from uav_predict.errors import CheckpointError, UavPredictError
from uav_predict.model import MdnLstm
from uav_predict.training.config import RunConfig
from uav_predict.training.record import LAST_FILE, member_name

LOG = logging.getLogger(__name__)


@dataclass
class TrainingState:
    """Where a run stands after its last finished epoch (0 for a new run).

    Attributes:
        history: One dict per finished epoch (keys ``record.HISTORY_FIELDS``).
        epoch: Epochs finished.
        best_val_nll: The best validation NLL so far (scaled frame; inf before epoch 1).
        best_epoch: Its epoch (1-based; 0 before epoch 1).
        epochs_since_best: Finished epochs since ``best_epoch``.
        resumed_by: The command line of every resume of the run, oldest first.
    """

    history: list[dict[str, float]] = field(default_factory=list)
    epoch: int = 0
    best_val_nll: float = math.inf
    best_epoch: int = 0
    epochs_since_best: int = 0
    resumed_by: list[str] = field(default_factory=list)


def tracks_fingerprint(tracks: Sequence[np.ndarray]) -> str:
    """SHA-256 of the tracks' float64 values and lengths (a resume must see the same data)."""
    digest = hashlib.sha256()
    for track in tracks:
        values = np.ascontiguousarray(track, dtype=np.float64)
        digest.update(np.int64(values.size).tobytes())
        digest.update(values.tobytes())
    return digest.hexdigest()


def check_resume_config(stored: dict[str, Any], config: RunConfig, path: Path) -> None:
    """Raise ConfigError if ``config`` differs from the stored run in anything but epochs (a
    section the stored run lacks, such as ``distill`` before it existed, is its defaults)."""
    current = to_mapping(config)
    defaults = to_mapping(RunConfig())
    current['train'].pop('epochs')
    stored = json.loads(json.dumps(stored))
    stored.get('train', {}).pop('epochs', None)
    differences = [f'{section}.{key}' for section in current
                   for key in current[section]
                   if stored.get(section, defaults[section]).get(key) != current[section][key]]
    if differences:
        msg = (f'cannot resume {path}: the config differs from the interrupted run in '
               f'{", ".join(differences)} (only train.epochs may change)')
        raise ConfigError(msg)


def check_fingerprint(checkpoint: dict[str, Any], fingerprint: str, path: Path) -> None:
    """Raise ConfigError if the checkpoint's run trained on other tracks than ``fingerprint``."""
    if checkpoint.get('data_fingerprint') != fingerprint:
        msg = (f'cannot resume {path}: the training tracks differ from those of the '
               f'interrupted run (fingerprint {fingerprint[:12]} vs '
               f'{str(checkpoint.get("data_fingerprint"))[:12]})')
        raise ConfigError(msg)


def restore_state(checkpoint: dict[str, Any], path: Path, optimizer: torch.optim.Optimizer,
                  scheduler: torch.optim.lr_scheduler.LRScheduler, train_rng: np.random.Generator,
                  command_line: str | None) -> TrainingState:
    """Load the optimiser, scheduler and RNG states of ``checkpoint`` (read from ``path``) in
    place and return the run's state, with ``command_line`` appended to its resumes.

    Raises:
        CheckpointError: If the checkpoint lacks a usable training state.
    """
    try:
        optimizer.load_state_dict(checkpoint['optimizer'])
        scheduler.load_state_dict(checkpoint['scheduler'])
        train_rng.bit_generator.state = json.loads(checkpoint['numpy_rng'])
        torch.set_rng_state(checkpoint['torch_rng'])
        state = TrainingState(
            history=[dict(row) for row in checkpoint['history']],
            epoch=int(checkpoint['epoch']), best_val_nll=float(checkpoint['best_val_nll']),
            best_epoch=int(checkpoint['best_epoch']),
            epochs_since_best=int(checkpoint['epochs_since_best']),
            resumed_by=list(checkpoint.get('resumed_by', [])))
    except (KeyError, ValueError, TypeError, RuntimeError) as exc:
        msg = f'checkpoint {path} lacks usable training state for --resume ({exc!r})'
        raise CheckpointError(msg) from exc
    state.resumed_by.append(command_line or '')
    LOG.info('resuming after epoch %d (best %.4f at epoch %d)', state.epoch, state.best_val_nll,
             state.best_epoch)
    return state


def save_resume_point(path: Path, model: MdnLstm, config: RunConfig,
                      optimizer: torch.optim.Optimizer,
                      scheduler: torch.optim.lr_scheduler.LRScheduler,
                      train_rng: np.random.Generator, state: TrainingState,
                      fingerprint: str) -> None:
    """Write ``last.pt``: everything :func:`restore_state` reads back, plus the weights."""
    save_checkpoint(path, model, run_config=to_mapping(config),
                    optimizer=optimizer.state_dict(), scheduler=scheduler.state_dict(),
                    numpy_rng=_rng_state_json(train_rng), torch_rng=torch.get_rng_state(),
                    history=state.history, epoch=state.epoch, best_val_nll=state.best_val_nll,
                    best_epoch=state.best_epoch, epochs_since_best=state.epochs_since_best,
                    resumed_by=state.resumed_by, data_fingerprint=fingerprint)


def _rng_state_json(rng: np.random.Generator) -> str:
    # JSON string: the PCG64 state holds 128-bit ints, kept out of the weights_only pickle.
    return json.dumps(rng.bit_generator.state)


def resume_source(out_dir: Path, seeds: Sequence[int] | None) -> Path:
    """The ``last.pt`` whose config a resume without a config file continues with: the run's
    own, or for an ensemble (``seeds``) that of the first member that has one (the members
    share it up to the seed).

    Raises:
        UavPredictError: If no member of ``seeds`` has a ``last.pt``.
    """
    if seeds is None:
        return out_dir / LAST_FILE
    for seed in seeds:
        path = out_dir / member_name(seed) / LAST_FILE
        if path.exists():
            return path
    msg = (f'nothing to resume in {out_dir}: no member of --seeds has a {LAST_FILE} '
           '(pass --config to start them)')
    raise UavPredictError(msg)
