"""The training loop: :func:`train` cuts and splits the windows, builds (or restores) the
model and optimiser, runs the epochs and publishes the best model.

Per epoch: the training windows are augmented afresh (:mod:`uav_predict.data.augment`; with
``augment.miss_fraction`` some of their observed frames are then hidden and filled by
interpolation, :func:`~uav_predict.predictors.gaps.fill_holes`, as the model reads a window
with missed detections), encoded (:func:`uav_predict.model.encode_inputs`; a
``presence_input`` model also gets which frames were detected), shuffled with the run's numpy
Generator, and fed in mini-batches; loss is the mean NLL per future point in the scaled frame
(pixel NLL minus ``2 log scale``, a constant per window, so that slow and fast windows weigh
the same; with a ``distill`` section, the loss of :mod:`uav_predict.training.distill` on the
teachers' draws), Adam with exponential learning-rate decay per epoch, gradient-norm
clipping. The validation windows are augmented once with their own stream (same distribution
as training, same windows every epoch), and early stopping watches their NLL. After every
epoch the run's files are rewritten (:mod:`uav_predict.training.record`,
:mod:`uav_predict.training.resume`).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from uav_common.configuration import to_mapping
from uav_common.files import atomic_write_text
from uav_predict.checkpoint import model_from_checkpoint, read_checkpoint, save_checkpoint
from uav_predict.data.augment import AugmentConfig, augment_misses, augment_windows
from uav_predict.data.windows import TrainingWindows, cut_training_windows
from uav_predict.errors import UavPredictError
from uav_predict.model import (
    MdnLstm,
    ModelConfig,
    cv_extrapolation_matrix,
    encode_inputs,
    nll,
    scaled_targets,
)
from uav_predict.predictors.base import ImageFrames
from uav_predict.predictors.gaps import fill_holes
from uav_predict.training.config import RunConfig, TrainConfig
from uav_predict.training.distill import distilled_loss, load_teachers
from uav_predict.training.record import (
    CONFIG_FILE,
    CURVE_FILE,
    LAST_FILE,
    PARTIAL_BEST_FILE,
    RUN_FILES,
    config_document,
    plot_training_curve,
    publish_best,
    remove_stale_temporaries,
    resumed_document,
    write_history,
)
from uav_predict.training.resume import (
    TrainingState,
    check_fingerprint,
    check_resume_config,
    restore_state,
    save_resume_point,
    tracks_fingerprint,
)

LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainResult:
    """Outcome of :func:`train`.

    Attributes:
        out_dir: MODEL_DIR.
        history: One dict per epoch (keys ``HISTORY_FIELDS``).
        best_epoch: Epoch (1-based) of ``model.pt``.
        best_val_nll: Its validation NLL per point (scaled frame).
        stopped_early: True if patience ran out before ``epochs``.
    """

    out_dir: Path
    history: list[dict[str, float]]
    best_epoch: int
    best_val_nll: float
    stopped_early: bool


def split_tracks(count: int, validation_fraction: float,
                 rng: np.random.Generator) -> np.ndarray:
    """``[count]`` bool, True for validation tracks (at least one, and at least one not)."""
    if count < 2:
        msg = f'need at least 2 usable tracks for a train/validation split, got {count}'
        raise UavPredictError(msg)
    n_val = min(max(1, round(validation_fraction * count)), count - 1)
    is_val = np.zeros(count, dtype=bool)
    is_val[rng.permutation(count)[:n_val]] = True
    return is_val


@dataclass
class EncodedWindows:
    """Windows ready for the network (float32 tensors, scaled frame of each window)."""

    features: torch.Tensor  # [W, T, F] scaled frame (F: ModelConfig.input_features)
    targets: torch.Tensor  # [W, N, 2] scaled frame
    scale_px: torch.Tensor  # [W] px


def encode_windows(observed_px: np.ndarray, future_px: np.ndarray, floor_px: float,
                   frames: ImageFrames | None = None, *, present: np.ndarray | None = None,
                   presence_input: bool = False) -> EncodedWindows:
    """Pixel windows (``[W, T, 2]``, ``[W, N, 2]``) as network inputs and scaled targets.

    ``frames`` (one per window) adds the image-position features of ``position_input``.
    ``present [W, T]`` (False: a missed frame) fills the missed frames by interpolation
    between the detected ones (:func:`~uav_predict.predictors.gaps.fill_holes`) before
    anything is computed from the window; ``presence_input`` appends it as the last feature
    (all ones without ``present``).
    """
    if present is not None:
        observed_px = fill_holes(observed_px, present)
    # Relative to the last observation before the float32 cast (sub-pixel precision).
    origin = observed_px[:, -1:, :]
    observed = torch.from_numpy((observed_px - origin).astype(np.float32))
    future = torch.from_numpy((future_px - origin).astype(np.float32))
    position = (None if frames is None
                else torch.from_numpy(frames.position_features(observed_px).astype(np.float32)))
    presence = None
    if presence_input:
        presence = (torch.ones(observed.shape[:2]) if present is None
                    else torch.from_numpy(present.astype(np.float32)))
    features, last, scale = encode_inputs(observed, floor_px, position, presence)
    return EncodedWindows(features, scaled_targets(future, last, scale), scale)


def augmented_inputs(windows: TrainingWindows, frames: ImageFrames | None,
                     rng: np.random.Generator, augment: AugmentConfig,
                     model: ModelConfig) -> EncodedWindows:
    """``windows`` augmented (:func:`~uav_predict.data.augment.augment_windows`, then the
    missed detections of :func:`~uav_predict.data.augment.augment_misses`, both from ``rng``)
    and encoded for ``model``."""
    observed, future = augment_windows(windows.observed_px, windows.future_px, rng, augment)
    present = augment_misses(rng, observed.shape[0], observed.shape[1], augment)
    return encode_windows(observed, future, model.scale_floor_px, frames, present=present,
                          presence_input=model.presence_input)


def _evaluate(model: MdnLstm, data: EncodedWindows, batch_size: int = 8192) -> tuple[float, float]:
    """Mean NLL per point (scaled frame) and mean FDE at the last step (pixels)."""
    model.eval()
    total_nll, total_fde = 0.0, 0.0
    count = data.features.shape[0]
    with torch.no_grad():
        for start in range(0, count, batch_size):
            stop = min(start + batch_size, count)
            distribution = model(data.features[start:stop])
            target = data.targets[start:stop]
            total_nll += float(-distribution.log_prob(target).sum())
            error = torch.linalg.vector_norm(distribution.mean[:, -1] - target[:, -1], dim=-1)
            total_fde += float((error * data.scale_px[start:stop]).sum())
    points = count * data.targets.shape[1]
    return total_nll / points, total_fde / count


def _baseline_fde(val: EncodedWindows, config: ModelConfig) -> dict[str, float]:
    """Validation FDE at the last step (pixels, same augmented windows) of simple predictors.

    A reference for the ``val_fde_px`` column: the network should beat these.
    """
    if val.features.shape[0] == 0:
        return {}
    relative = val.features[..., 0:2].double()  # [W, T, 2] scaled frame
    target = val.targets[:, -1].double()  # [W, 2]
    scale = val.scale_px.double()
    result = {'last_point': float((torch.linalg.vector_norm(target, dim=-1) * scale).mean())}
    for name in ('last_two', 'least_squares', 'kalman_cv'):
        A = cv_extrapolation_matrix(config.observed, config.horizon, name)[-1]  # [T]
        guess = torch.einsum('t,wtd->wd', torch.from_numpy(A), relative)
        error = torch.linalg.vector_norm(guess - target, dim=-1) * scale
        result[name] = float(error.mean())
    return result


def _window_frames(frames: ImageFrames | None, windows: TrainingWindows) -> ImageFrames | None:
    """The image frame of each window's track (None for models without position input)."""
    return None if frames is None else frames.select(windows.track)


def _train_epoch(model: MdnLstm, optimizer: torch.optim.Optimizer, windows: TrainingWindows,
                 frames: ImageFrames | None, config: RunConfig, rng: np.random.Generator,
                 progress: bool, teachers: Sequence[MdnLstm] = ()) -> float:
    """One pass over freshly augmented, shuffled training windows; mean loss per point (the
    NLL, or with ``teachers`` the distilled loss of :mod:`uav_predict.training.distill`)."""
    tc = config.train
    data = augmented_inputs(windows, frames, rng, config.augment, config.model)
    order = torch.from_numpy(rng.permutation(len(windows)))
    model.train()
    total, seen = 0.0, 0
    batches = range(0, len(windows), tc.batch_size)
    for start in tqdm(batches, desc='batches', unit='batch', leave=False,
                      disable=not progress):
        index = order[start:start + tc.batch_size]
        features, targets = data.features[index], data.targets[index]
        loss = (distilled_loss(model, teachers, features, targets, config.distill, rng)
                if teachers else nll(model(features), targets))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), tc.gradient_clip)
        optimizer.step()
        total += float(loss.detach()) * index.numel()
        seen += index.numel()
    return total / max(seen, 1)


def train(tracks: Sequence[np.ndarray], config: RunConfig, out_dir: str | Path, *,
          frames: ImageFrames | None = None, resume: bool = False,
          data_path: str | None = None, command_line: str | None = None,
          progress: bool = True) -> TrainResult:
    """Train an RNN-MDN on pixel tracks and write MODEL_DIR.

    Args:
        tracks: ``[T_i, 2]`` pixel tracks (complete, one point per frame).
        config: The run configuration.
        out_dir: MODEL_DIR.
        frames: The image frame of each track; required (and only used) when
            ``config.model.position_input``.
        resume: Continue from ``out_dir/last.pt`` (its config must equal ``config`` except
            ``train.epochs``).
        data_path: Recorded in ``config.yaml``.
        command_line: Recorded in ``config.yaml``.
        progress: Show tqdm progress bars.

    Raises:
        UavPredictError: On unusable tracks, missing or mismatched ``frames`` for a
            ``position_input`` model, or an existing run in ``out_dir`` without ``resume``.
        CheckpointError: If ``resume`` and ``last.pt`` is missing or bad.
        ConfigError: If ``resume`` and the config changed.
    """
    out_dir = Path(out_dir)
    last_path = out_dir / LAST_FILE
    if not resume and last_path.exists():
        msg = f'{out_dir} already holds a training run; pass --resume or choose another --out'
        raise UavPredictError(msg)
    if config.model.position_input:
        if frames is None:
            msg = ('model.position_input needs the image frame of every training track '
                   '(a synthetic dataset gives its intrinsics)')
            raise UavPredictError(msg)
        if len(frames) != len(tracks):
            msg = f'{len(frames)} image frames for {len(tracks)} training tracks'
            raise UavPredictError(msg)
    else:
        frames = None
    checkpoint = read_checkpoint(last_path) if resume else None
    if checkpoint is not None:
        check_resume_config(checkpoint.get('run_config', {}), config, last_path)
    remove_stale_temporaries(out_dir, RUN_FILES)

    threads_before = torch.get_num_threads()
    torch.set_num_threads(config.train.num_threads)
    try:
        return _train(tracks, frames, config, out_dir, checkpoint, data_path=data_path,
                      command_line=command_line, progress=progress)
    finally:
        torch.set_num_threads(threads_before)


@dataclass(frozen=True)
class _RunData:
    """A run's windows, cut and split once.

    Attributes:
        train_windows: The training windows (augmented afresh every epoch).
        train_frames: Their image frames (None for models without position input).
        val: The validation windows, augmented once and encoded.
        baselines: Validation FDE of simple predictors (:func:`_baseline_fde`).
        fingerprint: :func:`~uav_predict.training.resume.tracks_fingerprint` of the tracks.
        window_counts: ``{'train': ..., 'validation': ...}`` windows.
    """

    train_windows: TrainingWindows
    train_frames: ImageFrames | None
    val: EncodedWindows
    baselines: dict[str, float]
    fingerprint: str
    window_counts: dict[str, int]


@dataclass
class _Run:
    """A training run in progress: what its epochs read and update."""

    config: RunConfig
    out_dir: Path
    data: _RunData
    model: MdnLstm
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    train_rng: np.random.Generator
    state: TrainingState
    teachers: list[MdnLstm]


def _train(tracks: Sequence[np.ndarray], frames: ImageFrames | None, config: RunConfig,
           out_dir: Path, checkpoint: dict[str, Any] | None, *, data_path: str | None,
           command_line: str | None, progress: bool) -> TrainResult:
    """The body of :func:`train` (``checkpoint``: the checked ``last.pt`` when resuming)."""
    tc = config.train
    last_path = out_dir / LAST_FILE
    teachers = load_teachers(config.distill, config.model)
    fingerprint = tracks_fingerprint(tracks)
    if checkpoint is not None:
        check_fingerprint(checkpoint, fingerprint, last_path)
    split_rng, val_rng, train_rng = (np.random.default_rng(s)
                                     for s in np.random.SeedSequence(tc.seed).spawn(3))
    data = _cut_and_split(tracks, frames, config, split_rng, val_rng, fingerprint)

    torch.manual_seed(tc.seed)
    model = (MdnLstm(config.model) if checkpoint is None
             else model_from_checkpoint(checkpoint, last_path))
    optimizer, scheduler = _optimiser(model, tc)
    state = (TrainingState() if checkpoint is None
             else restore_state(checkpoint, last_path, optimizer, scheduler, train_rng,
                                command_line))
    if checkpoint is None:
        document = config_document(config, data_path=data_path, command_line=command_line,
                                   windows=data.window_counts, baselines=data.baselines,
                                   resumed=state.resumed_by)
    else:
        document = resumed_document(out_dir, config, state.resumed_by)
    atomic_write_text(out_dir / CONFIG_FILE, document)

    run = _Run(config, out_dir, data, model, optimizer, scheduler, train_rng, state, teachers)
    stopped_early = _run_epochs(run, progress)
    if stopped_early:
        LOG.info('early stop: no better validation NLL for %d epochs', tc.patience)
    publish_best(out_dir, state.best_epoch)
    return TrainResult(out_dir, state.history, state.best_epoch, state.best_val_nll,
                       stopped_early)


def _cut_and_split(tracks: Sequence[np.ndarray], frames: ImageFrames | None, config: RunConfig,
                   split_rng: np.random.Generator, val_rng: np.random.Generator,
                   fingerprint: str) -> _RunData:
    """The run's windows split by track, the validation ones augmented with ``val_rng``."""
    mc = config.model
    windows = cut_training_windows(tracks, mc.observed, mc.horizon, config.train.stride)
    owners = np.unique(windows.track)
    is_val_track = np.zeros(len(tracks), dtype=bool)
    is_val_track[owners] = split_tracks(owners.size, config.train.validation_fraction,
                                        split_rng)
    val_windows = windows.select(is_val_track[windows.track])
    train_windows = windows.select(~is_val_track[windows.track])
    LOG.info('%d tracks (%d usable): %d training windows, %d validation windows',
             len(tracks), owners.size, len(train_windows), len(val_windows))
    val = augmented_inputs(val_windows, _window_frames(frames, val_windows), val_rng,
                           config.augment, mc)
    return _RunData(train_windows, _window_frames(frames, train_windows), val,
                    _baseline_fde(val, mc), fingerprint,
                    {'train': len(train_windows), 'validation': len(val_windows)})


def _optimiser(model: MdnLstm, tc: TrainConfig
               ) -> tuple[torch.optim.Optimizer, torch.optim.lr_scheduler.LRScheduler]:
    """Adam and its exponential learning-rate decay per epoch."""
    optimizer = torch.optim.Adam(model.parameters(), lr=tc.learning_rate, betas=tc.adam_betas)
    return optimizer, torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=tc.lr_decay)


def _run_epochs(run: _Run, progress: bool) -> bool:
    """The epochs after ``run.state.epoch`` up to ``train.epochs``, or until patience runs
    out; True if it did."""
    tc, state = run.config.train, run.state
    stopped_early = state.epochs_since_best >= tc.patience
    epochs = tqdm(range(state.epoch, tc.epochs), desc='epochs', unit='epoch',
                  disable=not progress, initial=state.epoch, total=tc.epochs)
    for epoch in epochs:
        if stopped_early:
            break
        row = _epoch(run, epoch, progress)
        _record_epoch(run, row, epoch + 1)
        stopped_early = state.epochs_since_best >= tc.patience
        epochs.set_postfix(train=f'{row["train_nll"]:.3f}', val=f'{row["val_nll"]:.3f}',
                           fde=f'{row["val_fde_px"]:.1f}px')
        LOG.debug('epoch %d: train %.4f val %.4f fde %.2f px (%.0f windows/s)', epoch + 1,
                  row['train_nll'], row['val_nll'], row['val_fde_px'], row['windows_per_s'])
    epochs.close()
    return stopped_early


def _epoch(run: _Run, epoch: int, progress: bool) -> dict[str, float]:
    """Train epoch ``epoch`` (0-based) and validate; its history row.

    Raises:
        UavPredictError: If the training or validation NLL is not finite.
    """
    learning_rate = run.optimizer.param_groups[0]['lr']
    started = time.perf_counter()
    train_nll = _train_epoch(run.model, run.optimizer, run.data.train_windows,
                             run.data.train_frames, run.config, run.train_rng, progress,
                             run.teachers)
    elapsed = time.perf_counter() - started
    val_nll, val_fde = _evaluate(run.model, run.data.val)
    run.scheduler.step()
    if not math.isfinite(train_nll) or not math.isfinite(val_nll):
        msg = (f'training diverged at epoch {epoch + 1} (train NLL {train_nll}, val NLL '
               f'{val_nll}); lower train.learning_rate or gradient_clip')
        raise UavPredictError(msg)
    return {'epoch': epoch + 1, 'train_nll': train_nll, 'val_nll': val_nll,
            'val_fde_px': val_fde, 'learning_rate': learning_rate,
            'windows_per_s': len(run.data.train_windows) / elapsed}


def _record_epoch(run: _Run, row: dict[str, float], epoch: int) -> None:
    """Add a finished epoch (1-based) to the state and rewrite the run's files."""
    state, out_dir = run.state, run.out_dir
    state.history.append(row)
    state.epoch = epoch
    if row['val_nll'] < state.best_val_nll:
        state.best_val_nll, state.best_epoch, state.epochs_since_best = row['val_nll'], epoch, 0
        save_checkpoint(out_dir / PARTIAL_BEST_FILE, run.model, epoch=epoch,
                        val_nll=row['val_nll'], run_config=to_mapping(run.config))
    else:
        state.epochs_since_best += 1
    save_resume_point(out_dir / LAST_FILE, run.model, run.config, run.optimizer, run.scheduler,
                      run.train_rng, state, run.data.fingerprint)
    write_history(out_dir, state.history)
    plot_training_curve(state.history, out_dir / CURVE_FILE, state.best_epoch,
                        run.data.baselines)
