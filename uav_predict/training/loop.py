"""Training the RNN-MDN on synthetic tracks (the core of ``uav-predict train``, whose
command line is :mod:`uav_predict.commands.train`).

The core, :func:`train`, takes a list of ``[T, 2]`` pixel tracks, so it does not depend on the
dataset file format. Windows of ``observed`` + ``horizon`` points are cut from every track with
a configurable stride and held as one tensor; the validation split is by trajectory (all
windows of a track are on one side), so overlapping windows cannot leak into validation.

Per epoch: the training windows are augmented afresh (:mod:`uav_predict.augment`), encoded
(:func:`uav_predict.model.encode_inputs`), shuffled with the run's numpy Generator, and fed in
mini-batches; loss is the mean NLL per future point in the scaled frame (pixel NLL minus
``2 log scale``, a constant per window, so that slow and fast windows weigh the same), Adam with
exponential learning-rate decay per epoch, gradient-norm clipping. The validation windows are
augmented once with their own stream (same distribution as training, same windows every
epoch), and early stopping watches their NLL.

MODEL_DIR receives, each written atomically: ``model.pt`` (best validation NLL), ``last.pt``
(everything needed to resume: model, optimizer, scheduler, RNG states, epoch, history),
``config.yaml`` (model, augment and train config, seed, data path, exact command line),
``history.csv`` and ``training_curve.png``. A resumed run continues exactly where the
interrupted one stopped: same windows, same shuffles, same weights as an uninterrupted run.

A ``model.pt`` is always the model of a finished run. While the run trains, the best
checkpoint so far is ``model.partial.pt``; only when the run finishes (epoch limit or early
stop) is it renamed to ``model.pt``, the run's last step. A run that was killed, interrupted
or diverged therefore leaves ``model.partial.pt`` and ``last.pt`` but no ``model.pt``
(:func:`uav_predict.predictors.rnn_mdn.load_predictor` refuses the folder and says so; the
partial file can still be loaded by its path), and ``--resume`` finishes it. A resume that
raises the epoch limit of a finished run keeps that run's ``model.pt`` until it finishes in
turn (then with the better of the two). A run also removes, on start, the hidden temporary
files a killed run left beside its outputs (``.training_curve.XXXXXXXX.png``,
``.last.pt.XXXXXXXX.tmp``, ...: exactly the names :mod:`uav_synth.files` gives them).

With ``--seeds`` (:func:`train_ensemble`) MODEL_DIR becomes an ensemble: one member run per
seed in ``MODEL_DIR/seed<S>/`` (each exactly the run ``--seed S --out MODEL_DIR/seed<S>``
would write) and, once every member has finished, ``MODEL_DIR/ensemble.yaml``, which
:func:`uav_predict.predictors.rnn_mdn.load_predictor` loads as their equal-weight mixture.
``--workers N`` trains N members at a time, one spawned process each (each with
``train.num_threads`` torch threads). Member processes die with the parent (SIGKILL,
SIGTERM) and ignore SIGINT; a Ctrl-C makes the parent SIGKILL them at once, so nothing keeps
writing into MODEL_DIR after the command has ended (see :mod:`uav_synth.workers`).
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import logging
import math
import multiprocessing
import multiprocessing.connection
import os
import pickle
import re
import threading
import time
import traceback
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypedDict, cast

import numpy as np
import torch
import yaml
from tqdm import tqdm

from uav_predict.augment import AugmentConfig, augment_windows
from uav_predict.checkpoint import model_from_checkpoint, read_checkpoint, save_checkpoint
from uav_predict.errors import CheckpointError, UavPredictError
from uav_predict.model import (
    MdnLstm,
    ModelConfig,
    cv_extrapolation_matrix,
    encode_inputs,
    nll,
    scaled_targets,
)
from uav_predict.predictors.base import ImageFrames
from uav_predict.predictors.rnn_mdn import ENSEMBLE_FILE, MODEL_FILE, PARTIAL_MODEL_FILE
from uav_predict.windows import complete_track
from uav_synth.configuration import from_mapping, load_yaml, require, to_mapping
from uav_synth.errors import ConfigError
from uav_synth.files import atomic_path, atomic_write_text
from uav_synth.workers import bind_to_parent, kill_processes

LOG = logging.getLogger(__name__)

BEST_FILE = MODEL_FILE
PARTIAL_BEST_FILE = PARTIAL_MODEL_FILE
LAST_FILE = 'last.pt'
CONFIG_FILE = 'config.yaml'
HISTORY_FILE = 'history.csv'
CURVE_FILE = 'training_curve.png'
HISTORY_FIELDS = ('epoch', 'train_nll', 'val_nll', 'val_fde_px', 'learning_rate',
                  'windows_per_s')
# Every file a run writes into MODEL_DIR (their stale temporary files are removed on start).
RUN_FILES = (BEST_FILE, PARTIAL_BEST_FILE, LAST_FILE, CONFIG_FILE, HISTORY_FILE, CURVE_FILE)


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings.

    Attributes:
        seed: Seeds the split, the initial weights, augmentation and shuffling.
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
    stride: int = 2
    validation_fraction: float = 0.1
    batch_size: int = 1024
    epochs: int = 100
    learning_rate: float = 0.01
    lr_decay: float = 0.95
    patience: int = 10
    gradient_clip: float = 1.0
    adam_betas: tuple[float, float] = (0.8, 0.999)
    num_threads: int = 1

    def __post_init__(self) -> None:
        for name, low in (('seed', 0), ('stride', 1), ('batch_size', 1), ('epochs', 1),
                          ('patience', 1), ('num_threads', 1)):
            value = getattr(self, name)
            require(isinstance(value, int) and not isinstance(value, bool) and value >= low,
                    name, value, f'an integer >= {low}')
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
    """Everything a training run is made of (the YAML file's ``model``/``augment``/``train``)."""

    model: ModelConfig = field(default_factory=ModelConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


@dataclass(frozen=True)
class TrainingWindows:
    """Training windows cut from complete synthetic tracks (the evaluation's windows, with
    presence and clean flags, are :class:`uav_predict.windows.Windows`).

    Attributes:
        observed_px: ``[W, T, 2]`` pixels.
        future_px: ``[W, N, 2]`` pixels.
        track: ``[W]`` index of the source track.
    """

    observed_px: np.ndarray
    future_px: np.ndarray
    track: np.ndarray

    def select(self, mask: np.ndarray) -> TrainingWindows:
        return TrainingWindows(self.observed_px[mask], self.future_px[mask], self.track[mask])

    def __len__(self) -> int:
        return int(self.track.shape[0])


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


def cut_training_windows(tracks: Sequence[np.ndarray], observed: int, horizon: int,
                         stride: int) -> TrainingWindows:
    """All windows of ``observed + horizon`` consecutive points, ``stride`` frames apart.

    Args:
        tracks: ``[T_i, 2]`` pixel tracks, every point finite; shorter ones give no windows.

    Raises:
        UavPredictError: On a track of the wrong shape or with non-finite points.
    """
    length = observed + horizon
    pieces, owners = [], []
    for index, track in enumerate(tracks):
        track = complete_track(
            track, index, non_finite='has non-finite points (synthetic tracks must be complete)')
        if track.shape[0] < length:
            continue
        view = np.lib.stride_tricks.sliding_window_view(track, length, axis=0)[::stride]
        pieces.append(view.transpose(0, 2, 1))  # [W_i, length, 2]
        owners.append(np.full(view.shape[0], index))
    if not pieces:
        return TrainingWindows(np.zeros((0, observed, 2)), np.zeros((0, horizon, 2)),
                               np.zeros(0, dtype=int))
    windows = np.concatenate(pieces)
    return TrainingWindows(windows[:, :observed].copy(), windows[:, observed:].copy(),
                           np.concatenate(owners))


def tracks_fingerprint(tracks: Sequence[np.ndarray]) -> str:
    """SHA-256 of the tracks' float64 values and lengths (a resume must see the same data)."""
    digest = hashlib.sha256()
    for track in tracks:
        values = np.ascontiguousarray(track, dtype=np.float64)
        digest.update(np.int64(values.size).tobytes())
        digest.update(values.tobytes())
    return digest.hexdigest()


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

    features: torch.Tensor  # [W, T, 4] scaled frame
    targets: torch.Tensor  # [W, N, 2] scaled frame
    scale_px: torch.Tensor  # [W] px


def encode_windows(observed_px: np.ndarray, future_px: np.ndarray, floor_px: float,
                   frames: ImageFrames | None = None) -> EncodedWindows:
    """Pixel windows (``[W, T, 2]``, ``[W, N, 2]``) as network inputs and scaled targets.

    ``frames`` (one per window) adds the image-position features of ``position_input``.
    """
    # Relative to the last observation before the float32 cast (sub-pixel precision).
    origin = observed_px[:, -1:, :]
    observed = torch.from_numpy((observed_px - origin).astype(np.float32))
    future = torch.from_numpy((future_px - origin).astype(np.float32))
    position = (None if frames is None
                else torch.from_numpy(frames.position_features(observed_px).astype(np.float32)))
    features, last, scale = encode_inputs(observed, floor_px, position)
    return EncodedWindows(features, scaled_targets(future, last, scale), scale)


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


def _rng_state_json(rng: np.random.Generator) -> str:
    # JSON string: the PCG64 state holds 128-bit ints, kept out of the weights_only pickle.
    return json.dumps(rng.bit_generator.state)


def _write_history(out_dir: Path, history: list[dict[str, float]]) -> None:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=HISTORY_FIELDS, lineterminator='\n')
    writer.writeheader()
    for row in history:
        writer.writerow({k: row[k] for k in HISTORY_FIELDS})
    atomic_write_text(out_dir / HISTORY_FILE, buffer.getvalue())


def plot_training_curve(history: list[dict[str, float]], path: Path, best_epoch: int,
                        baselines: dict[str, float] | None = None) -> None:
    """Train and validation NLL per epoch (left) and validation FDE in pixels (right).

    ``baselines``: FDE of simple predictors on the same validation windows, drawn as
    horizontal lines so the curve can be judged at a glance.
    """
    import matplotlib

    matplotlib.use('Agg')
    from matplotlib import pyplot
    from matplotlib.ticker import MaxNLocator

    epochs = [row['epoch'] for row in history]
    figure, (left, right) = pyplot.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    left.plot(epochs, [row['train_nll'] for row in history], marker='.', label='train')
    left.plot(epochs, [row['val_nll'] for row in history], marker='.', label='validation')
    left.axvline(best_epoch, color='grey', linestyle=':', label=f'best (epoch {best_epoch})')
    left.set_xlabel('epoch')
    left.set_ylabel('NLL per point (scaled frame)')
    left.legend()
    left.grid(alpha=0.3)
    right.plot(epochs, [row['val_fde_px'] for row in history], marker='.', color='C1',
               label='RNN-MDN')
    fde = [row['val_fde_px'] for row in history]
    for index, (name, value) in enumerate(sorted((baselines or {}).items())):
        right.axhline(value, color=f'C{index + 2}', linestyle='--',
                      label=f'{name} {value:.1f} px')
    # Keep the model's curve readable: far-off baselines stay in the legend only.
    top = max(max(fde), min((baselines or {'': max(fde)}).values()))
    right.set_ylim(0.0, 1.3 * top)
    right.legend()
    right.set_xlabel('epoch')
    right.set_ylabel('validation FDE at last step [px]')
    right.grid(alpha=0.3)
    for axis in (left, right):
        axis.xaxis.set_major_locator(MaxNLocator(integer=True))
    figure.suptitle('RNN-MDN training')
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format='png', dpi=100)
    pyplot.close(figure)


def portable_path(text: str) -> str:
    """A path as ``config.yaml`` records it, without the machine's folders: as given when
    relative, else relative to the working folder when inside it, else just its name."""
    path = Path(text)
    if not path.is_absolute() or not path.name:
        return text
    pairs: tuple[tuple[Path, Path], ...]
    try:
        cwd = Path.cwd()
        pairs = ((path, cwd), (path.resolve(), cwd.resolve()))
    except OSError:
        pairs = ()
    for candidate, base in pairs:
        try:
            return str(candidate.relative_to(base))
        except ValueError:
            continue
    return path.name


# An absolute path inside free text (a word starting with '/', also after '=' as in --x=/a/b).
_ABSOLUTE_WORD = re.compile(r"(?<![\w.\-/~:])/[^\s'\"]+")


def portable_text(text: str) -> str:
    """``text`` with every absolute path in it made portable (:func:`portable_path`)."""
    return _ABSOLUTE_WORD.sub(lambda m: portable_path(m.group()), text)


def _config_document(config: RunConfig, *, data_path: str | None, command_line: str | None,
                     windows: dict[str, int], baselines: dict[str, float],
                     resumed: list[str]) -> str:
    # No machine-specific absolute paths in the record (a committed config.yaml is read
    # anywhere): the data path and every absolute path of the command made portable.
    if command_line is not None:
        command_line = portable_text(command_line)
    document: dict[str, Any] = {
        **to_mapping(config),
        'seed': config.train.seed,
        'data': None if data_path is None else portable_path(data_path),
        'command': command_line,
        'resumed_by': resumed,
        'windows': windows,
        'validation_fde_px_baselines': baselines,
        'torch_version': str(torch.__version__),
    }
    return yaml.safe_dump(document, sort_keys=False)


def _check_resume_config(stored: dict[str, Any], config: RunConfig, path: Path) -> None:
    """Raise ConfigError if ``config`` differs from the stored run in anything but epochs."""
    current = to_mapping(config)
    current['train'].pop('epochs')
    stored = json.loads(json.dumps(stored))
    stored.get('train', {}).pop('epochs', None)
    differences = [f'{section}.{key}' for section in current
                   for key in current[section]
                   if stored.get(section, {}).get(key) != current[section][key]]
    if differences:
        msg = (f'cannot resume {path}: the config differs from the interrupted run in '
               f'{", ".join(differences)} (only train.epochs may change)')
        raise ConfigError(msg)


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
        _check_resume_config(checkpoint.get('run_config', {}), config, last_path)
    remove_stale_temporaries(out_dir, RUN_FILES)

    threads_before = torch.get_num_threads()
    torch.set_num_threads(config.train.num_threads)
    try:
        return _train(tracks, frames, config, out_dir, checkpoint, data_path=data_path,
                      command_line=command_line, progress=progress)
    finally:
        torch.set_num_threads(threads_before)


def member_name(seed: int) -> str:
    """The folder of an ensemble's member trained with ``seed``."""
    return f'seed{seed}'


def train_ensemble(tracks: Sequence[np.ndarray], config: RunConfig, out_dir: str | Path,
                   seeds: Sequence[int], *, workers: int = 1, frames: ImageFrames | None = None,
                   resume: bool = False, data_path: str | None = None,
                   command_line: str | None = None, progress: bool = True) -> list[TrainResult]:
    """Train one member per seed into ``out_dir/seed<S>/``, then write ``out_dir/ensemble.yaml``.

    Each member is exactly the run :func:`train` makes with ``train.seed = S`` (same
    weights whatever ``workers`` is). ``ensemble.yaml`` is written, atomically, only after
    every member has finished, so a folder with one is always a complete ensemble.

    Args:
        tracks, config, frames, data_path, command_line: As for :func:`train`
            (``config.train.seed`` is replaced by each seed).
        out_dir: The ensemble folder.
        seeds: Distinct non-negative training seeds, one member each, in ``ensemble.yaml``'s
            order.
        workers: Members trained at the same time, each in its own spawned process
            (1 = one after another in this process).
        resume: Continue every member that has a ``last.pt``; start the others.
        progress: Progress bars (per epoch with one worker, per member with several).

    Returns:
        The members' results, in the order of ``seeds``.

    Raises:
        ConfigError: On an empty, repeated or negative seed list, or ``workers < 1``.
        UavPredictError: If, without ``resume``, ``out_dir`` already holds an ensemble or a
            member run; or if a member fails (named by its seed). Queued members are then
            not started, running ones finish; every finished epoch stays on disk for
            ``resume``. On a KeyboardInterrupt (Ctrl-C) the running member processes are
            killed at once, not waited for.
    """
    out_dir = Path(out_dir)
    seeds = list(seeds)
    require(bool(seeds) and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0
                                for s in seeds) and len(set(seeds)) == len(seeds),
            'seeds', seeds, 'a non-empty list of distinct integers >= 0')
    require(isinstance(workers, int) and not isinstance(workers, bool) and workers >= 1,
            'workers', workers, 'an integer >= 1')
    members = [out_dir / member_name(seed) for seed in seeds]
    if not resume:
        taken = [str(m) for m in members if (m / LAST_FILE).exists()]
        if (out_dir / ENSEMBLE_FILE).exists() or taken:
            msg = (f'{out_dir} already holds an ensemble or member runs '
                   f'({", ".join(taken) or ENSEMBLE_FILE}); pass --resume or choose another '
                   '--out')
            raise UavPredictError(msg)
    jobs = [(seed, member,
             dataclasses.replace(config, train=dataclasses.replace(config.train, seed=seed)),
             resume and (member / LAST_FILE).exists())
            for seed, member in zip(seeds, members, strict=True)]
    remove_stale_temporaries(out_dir, (ENSEMBLE_FILE,))
    options: _MemberOptions = {'frames': frames, 'data_path': data_path,
                               'command_line': command_line}
    results: dict[int, TrainResult] = {}
    if workers == 1 or len(jobs) == 1:
        for seed, member, member_config, member_resume in jobs:
            LOG.info('member %s', member_name(seed))
            try:
                results[seed] = train(tracks, member_config, member, resume=member_resume,
                                      progress=progress, **options)
            except Exception as exc:
                msg = f'ensemble member {member_name(seed)} failed: {exc}'
                raise UavPredictError(msg) from exc
    else:
        results = _train_members_in_processes(tracks, jobs, min(workers, len(jobs)), options,
                                              progress)
    names = [member_name(seed) for seed in seeds]
    atomic_write_text(out_dir / ENSEMBLE_FILE, yaml.safe_dump({'members': names},
                                                              default_flow_style=None))
    return [results[seed] for seed in seeds]


class _MemberOptions(TypedDict):
    """The keyword arguments of :func:`train` that every member of an ensemble shares."""

    frames: ImageFrames | None
    data_path: str | None
    command_line: str | None


def _train_members_in_processes(tracks: Sequence[np.ndarray],
                                jobs: list[tuple[int, Path, RunConfig, bool]], workers: int,
                                options: _MemberOptions, progress: bool
                                ) -> dict[int, TrainResult]:
    """:func:`train` for each job, in up to ``workers`` spawned processes at a time.

    Spawned, not forked: a forked child inherits torch's thread pools and locks in whatever
    state the parent's threads left them. Each member process is bound to this one
    (:func:`uav_synth.workers.bind_to_parent`): it dies when this process dies (SIGKILL,
    SIGTERM) and ignores SIGINT. On an exception here, above all the KeyboardInterrupt of a
    Ctrl-C, the running members are SIGKILLed at once rather than waited for; their finished
    epochs stay on disk for ``--resume``. When a member fails, queued members are not
    started, the running ones finish, then the failure is raised.

    Each member has its own result pipe, so a member killed at any point cannot leave a
    shared queue half-written.
    """
    context = multiprocessing.get_context('spawn')
    queued = list(jobs)
    running: dict[Any, tuple[int, Any]] = {}  # result pipe -> (seed, process)
    results: dict[int, TrainResult] = {}
    failure: tuple[int, BaseException] | None = None
    bar = tqdm(total=len(jobs), desc='members', unit='member', disable=not progress)
    try:
        with bar:
            while running or (queued and failure is None):
                while queued and failure is None and len(running) < workers:
                    seed, member, member_config, member_resume = queued.pop(0)
                    reader, writer = context.Pipe(duplex=False)
                    process = context.Process(
                        target=_train_member, name=f'train-{member_name(seed)}', daemon=True,
                        args=(writer, os.getpid(), tracks, member_config, member,
                              member_resume, options))
                    running[reader] = (seed, process)
                    process.start()
                    writer.close()
                # wait returns the readers it was given (typed as any waitable)
                ready = cast(list[multiprocessing.connection.Connection],
                             multiprocessing.connection.wait(list(running)))
                for reader in ready:
                    seed, process = running.pop(reader)
                    outcome = _member_outcome(reader, process)
                    reader.close()
                    if isinstance(outcome, TrainResult):
                        results[seed] = outcome
                        LOG.info('member %s: best validation NLL %.4f at epoch %d',
                                 member_name(seed), outcome.best_val_nll, outcome.best_epoch)
                        bar.update(1)
                        continue
                    if failure is None:
                        failure = (seed, outcome)
                    if running:
                        LOG.error('member %s failed (%s); waiting for the %d running '
                                  'member(s) to finish', member_name(seed), outcome,
                                  len(running))
    except BaseException:
        kill_processes(process for _, process in running.values())
        raise
    finally:
        for reader in running:
            reader.close()
    if failure is not None:
        seed, exc = failure
        msg = f'ensemble member {member_name(seed)} failed: {exc}'
        raise UavPredictError(msg) from exc
    return results


def _train_member(connection: Any, parent_pid: int, tracks: Sequence[np.ndarray],
                  config: RunConfig, out_dir: Path, resume: bool,
                  options: _MemberOptions) -> None:
    """The body of a member process: :func:`train`, then its result or error on
    ``connection`` (an exception that does not survive pickling is sent as its message).

    tqdm gets a thread lock: its default lock is a multiprocessing semaphore, which a member
    killed by Ctrl-C would leave for the resource tracker to report as leaked.
    """
    bind_to_parent(parent_pid)
    tqdm.set_lock(threading.RLock())
    try:
        outcome: tuple[str, Any] = ('ok', train(tracks, config, out_dir, resume=resume,
                                                progress=False, **options))
    except Exception as exc:
        try:
            error: BaseException = pickle.loads(pickle.dumps(exc))
        except Exception:  # e.g. an exception class with extra required arguments
            error = UavPredictError(f'{type(exc).__name__}: {exc}')
        outcome = ('error', (error, traceback.format_exc()))
    connection.send(outcome)
    connection.close()


def _member_outcome(reader: Any, process: Any) -> TrainResult | BaseException:
    """The result a finished member process sent, or the error it sent or died of."""
    try:
        status, payload = reader.recv()
    except (EOFError, OSError):
        process.join()
        return UavPredictError(f'its process died (exit code {process.exitcode})')
    process.join()
    if status == 'ok':
        return payload
    error, remote_traceback = payload
    LOG.debug('member process traceback:\n%s', remote_traceback)
    return error


def _train(tracks: Sequence[np.ndarray], frames: ImageFrames | None, config: RunConfig,
           out_dir: Path, checkpoint: dict[str, Any] | None, *, data_path: str | None,
           command_line: str | None, progress: bool) -> TrainResult:
    """The body of :func:`train` (``checkpoint``: the checked ``last.pt`` when resuming)."""
    mc, tc = config.model, config.train
    last_path = out_dir / LAST_FILE
    fingerprint = tracks_fingerprint(tracks)
    if checkpoint is not None and checkpoint.get('data_fingerprint') != fingerprint:
        msg = (f'cannot resume {last_path}: the training tracks differ from those of the '
               f'interrupted run (fingerprint {fingerprint[:12]} vs '
               f'{str(checkpoint.get("data_fingerprint"))[:12]})')
        raise ConfigError(msg)
    split_rng, val_rng, train_rng = (np.random.default_rng(s)
                                     for s in np.random.SeedSequence(tc.seed).spawn(3))

    windows = cut_training_windows(tracks, mc.observed, mc.horizon, tc.stride)
    owners = np.unique(windows.track)
    is_val_track = np.zeros(len(tracks), dtype=bool)
    is_val_track[owners] = split_tracks(owners.size, tc.validation_fraction, split_rng)
    val_windows = windows.select(is_val_track[windows.track])
    train_windows = windows.select(~is_val_track[windows.track])
    LOG.info('%d tracks (%d usable): %d training windows, %d validation windows',
             len(tracks), owners.size, len(train_windows), len(val_windows))

    val = encode_windows(*augment_windows(val_windows.observed_px, val_windows.future_px,
                                          val_rng, config.augment), mc.scale_floor_px,
                         _window_frames(frames, val_windows))
    baselines = _baseline_fde(val, mc)

    torch.manual_seed(tc.seed)
    model = MdnLstm(mc)
    optimizer = torch.optim.Adam(model.parameters(), lr=tc.learning_rate, betas=tc.adam_betas)
    scheduler = torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=tc.lr_decay)
    history: list[dict[str, float]] = []
    best_val, best_epoch, since_best, start_epoch = math.inf, 0, 0, 0
    resumed: list[str] = []
    if checkpoint is not None:
        model = model_from_checkpoint(checkpoint, last_path)
        optimizer = torch.optim.Adam(model.parameters(), lr=tc.learning_rate, betas=tc.adam_betas)
        scheduler = torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=tc.lr_decay)
        try:
            optimizer.load_state_dict(checkpoint['optimizer'])
            scheduler.load_state_dict(checkpoint['scheduler'])
            train_rng.bit_generator.state = json.loads(checkpoint['numpy_rng'])
            torch.set_rng_state(checkpoint['torch_rng'])
            history = [dict(row) for row in checkpoint['history']]
            start_epoch = int(checkpoint['epoch'])
            best_val = float(checkpoint['best_val_nll'])
            best_epoch = int(checkpoint['best_epoch'])
            since_best = int(checkpoint['epochs_since_best'])
            resumed = list(checkpoint.get('resumed_by', []))
        except (KeyError, ValueError, TypeError, RuntimeError) as exc:
            msg = f'checkpoint {last_path} lacks usable training state for --resume ({exc!r})'
            raise CheckpointError(msg) from exc
        resumed.append(command_line or '')
        LOG.info('resuming after epoch %d (best %.4f at epoch %d)', start_epoch, best_val,
                 best_epoch)

    window_counts = {'train': len(train_windows), 'validation': len(val_windows)}
    atomic_write_text(out_dir / CONFIG_FILE, _config_document(
        config, data_path=data_path, command_line=command_line, windows=window_counts,
        baselines=baselines, resumed=resumed) if checkpoint is None else _resumed_document(
        out_dir, config, resumed))

    stopped_early = since_best >= tc.patience
    epochs = tqdm(range(start_epoch, tc.epochs), desc='epochs', unit='epoch',
                  disable=not progress, initial=start_epoch, total=tc.epochs)
    for epoch in epochs:
        if stopped_early:
            break
        learning_rate = optimizer.param_groups[0]['lr']
        started = time.perf_counter()
        train_nll = _train_epoch(model, optimizer, train_windows,
                                 _window_frames(frames, train_windows), config, train_rng,
                                 progress)
        elapsed = time.perf_counter() - started
        val_nll, val_fde = _evaluate(model, val)
        scheduler.step()
        if not math.isfinite(train_nll) or not math.isfinite(val_nll):
            msg = (f'training diverged at epoch {epoch + 1} (train NLL {train_nll}, val NLL '
                   f'{val_nll}); lower train.learning_rate or gradient_clip')
            raise UavPredictError(msg)
        history.append({'epoch': epoch + 1, 'train_nll': train_nll, 'val_nll': val_nll,
                        'val_fde_px': val_fde, 'learning_rate': learning_rate,
                        'windows_per_s': len(train_windows) / elapsed})
        if val_nll < best_val:
            best_val, best_epoch, since_best = val_nll, epoch + 1, 0
            save_checkpoint(out_dir / PARTIAL_BEST_FILE, model, epoch=epoch + 1,
                            val_nll=val_nll, run_config=to_mapping(config))
        else:
            since_best += 1
        stopped_early = since_best >= tc.patience
        save_checkpoint(last_path, model, run_config=to_mapping(config),
                        optimizer=optimizer.state_dict(), scheduler=scheduler.state_dict(),
                        numpy_rng=_rng_state_json(train_rng), torch_rng=torch.get_rng_state(),
                        history=history, epoch=epoch + 1, best_val_nll=best_val,
                        best_epoch=best_epoch, epochs_since_best=since_best,
                        resumed_by=resumed, data_fingerprint=fingerprint)
        _write_history(out_dir, history)
        plot_training_curve(history, out_dir / CURVE_FILE, best_epoch, baselines)
        epochs.set_postfix(train=f'{train_nll:.3f}', val=f'{val_nll:.3f}',
                           fde=f'{val_fde:.1f}px')
        LOG.debug('epoch %d: train %.4f val %.4f fde %.2f px (%.0f windows/s)', epoch + 1,
                  train_nll, val_nll, val_fde, history[-1]['windows_per_s'])
    epochs.close()
    if stopped_early:
        LOG.info('early stop: no better validation NLL for %d epochs', tc.patience)
    _publish_best(out_dir, best_epoch)
    return TrainResult(out_dir, history, best_epoch, best_val, stopped_early)


def _publish_best(out_dir: Path, best_epoch: int) -> None:
    """Rename the finished run's ``model.partial.pt`` onto ``model.pt`` (the last step).

    Without a ``model.partial.pt`` the run (a resume) found nothing better than the
    ``model.pt`` of the run it continued, which stays. One from an epoch other than
    ``best_epoch`` (possible only after a resume with fewer epochs than were already run) is
    not the best of the recorded history and is left unpublished, with a warning.
    """
    partial = out_dir / PARTIAL_BEST_FILE
    if not partial.exists():
        return
    epoch = read_checkpoint(partial).get('epoch')
    if epoch != best_epoch:
        LOG.warning('%s is from epoch %s, not the best epoch %d of the history: not renamed '
                    'to %s', partial, epoch, best_epoch, BEST_FILE)
        return
    os.replace(partial, out_dir / BEST_FILE)


def remove_stale_temporaries(folder: Path, names: Iterable[str]) -> list[Path]:
    """Remove the temporary files an interrupted run left in ``folder`` for ``names``.

    Only exact matches of the hidden names that :mod:`uav_synth.files` gives the temporary
    file of ``folder/<name>`` are removed: ``.<name>.XXXXXXXX.tmp`` (``atomic_write_bytes``)
    and ``.<stem>.XXXXXXXX<suffix>`` (``atomic_path``), where ``XXXXXXXX`` are mkstemp's
    eight random characters. Call it only where no other process is writing these files.

    Returns:
        The removed files.
    """
    patterns = []
    for name in names:
        stem, suffix = os.path.splitext(name)
        patterns.append(re.escape(f'.{name}.') + '[a-z0-9_]{8}' + re.escape('.tmp'))
        patterns.append(re.escape(f'.{stem}.') + '[a-z0-9_]{8}' + re.escape(suffix or '.tmp'))
    matcher = re.compile('|'.join(f'(?:{p})' for p in patterns))
    removed = []
    if folder.is_dir():
        for path in folder.iterdir():
            if matcher.fullmatch(path.name) and path.is_file():
                try:
                    path.unlink()
                except OSError as exc:
                    LOG.warning('cannot remove stale temporary file %s: %s', path, exc)
                    continue
                removed.append(path)
    if removed:
        LOG.info('removed %d temporary file(s) of an interrupted run in %s: %s', len(removed),
                 folder, ', '.join(p.name for p in removed))
    return removed


def _resumed_document(out_dir: Path, config: RunConfig, resumed: list[str]) -> str:
    """The existing config.yaml with the new epoch limit and the resume command appended."""
    try:
        document = yaml.safe_load((out_dir / CONFIG_FILE).read_text(encoding='utf-8')) or {}
    except (OSError, yaml.YAMLError):
        document = {}
    document['train'] = to_mapping(config.train)
    document['resumed_by'] = resumed
    return yaml.safe_dump(document, sort_keys=False)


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
                 progress: bool) -> float:
    """One pass over freshly augmented, shuffled training windows; mean NLL per point."""
    tc = config.train
    observed, future = augment_windows(windows.observed_px, windows.future_px, rng,
                                       config.augment)
    data = encode_windows(observed, future, config.model.scale_floor_px, frames)
    order = torch.from_numpy(rng.permutation(len(windows)))
    model.train()
    total, seen = 0.0, 0
    batches = range(0, len(windows), tc.batch_size)
    for start in tqdm(batches, desc='batches', unit='batch', leave=False,
                      disable=not progress):
        index = order[start:start + tc.batch_size]
        loss = nll(model(data.features[index]), data.targets[index])
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), tc.gradient_clip)
        optimizer.step()
        total += float(loss.detach()) * index.numel()
        seen += index.numel()
    return total / max(seen, 1)


def load_run_config(path: str | Path | None) -> RunConfig:
    """The run config from a YAML file (sections ``model``, ``augment``, ``train``)."""
    if path is None:
        return RunConfig()
    return load_yaml(RunConfig, path)


def tracks_from_dataset(path: str | Path) -> tuple[list[np.ndarray], ImageFrames]:
    """The ``[T, 2]`` pixel tracks of a synthetic dataset written by uav_synth, and their
    image frames (image width and principal point of each track's camera)."""
    from uav_synth.dataset import load_dataset

    dataset = load_dataset(path)
    records = list(getattr(dataset, 'records', dataset))
    tracks = [np.asarray(record.track_uv, dtype=float) for record in records]
    frames = ImageFrames(
        np.array([[r.intrinsics.cx_px, r.intrinsics.cy_px] for r in records],
                 dtype=float).reshape(-1, 2),
        np.array([r.intrinsics.width_px for r in records], dtype=float))
    return tracks, frames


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
