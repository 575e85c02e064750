"""Ensembles: one training run per seed in ``MODEL_DIR/seed<S>/``, then ``ensemble.yaml``
(:func:`train_ensemble`), the members trained one after another or in spawned processes.

Member processes die with the parent (SIGKILL, SIGTERM) and ignore SIGINT; a Ctrl-C makes the
parent SIGKILL them at once, so nothing keeps writing into MODEL_DIR after the command has
ended (see :mod:`uav_common.processes`).
"""

from __future__ import annotations

import dataclasses
import logging
import multiprocessing
import multiprocessing.connection
import os
import pickle
import threading
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypedDict, cast

import numpy as np
import yaml
from tqdm import tqdm

from uav_common.configuration import require
from uav_common.files import atomic_write_text
from uav_common.limits import SEED_MAX, capped_workers
from uav_common.processes import bind_to_parent, kill_processes
from uav_predict.errors import UavPredictError
from uav_predict.predictors.base import ImageFrames
from uav_predict.predictors.rnn_mdn import ENSEMBLE_FILE, ensemble_from_spec
from uav_predict.training.config import RunConfig
from uav_predict.training.loop import TrainResult, train
from uav_predict.training.record import LAST_FILE, member_name, remove_stale_temporaries

LOG = logging.getLogger(__name__)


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
            (1 = one after another in this process); at most the usable cores and the
            members (one log line says when fewer than asked).
        resume: Continue every member that has a ``last.pt``; start the others.
        progress: Progress bars (per epoch with one worker, per member with several).

    Returns:
        The members' results, in the order of ``seeds``.

    Raises:
        ConfigError: On an empty or repeated seed list, a seed outside ``0 .. 2**63 - 1``,
            or ``workers < 1``.
        UavPredictError: If, without ``resume``, ``out_dir`` already holds an ensemble or a
            member run; or if a member fails (named by its seed). Queued members are then
            not started, running ones finish; every finished epoch stays on disk for
            ``resume``. On a KeyboardInterrupt (Ctrl-C) the running member processes are
            killed at once, not waited for.
    """
    out_dir = Path(out_dir)
    seeds = list(seeds)
    _check_seeds_and_workers(seeds, workers)
    members = [out_dir / member_name(seed) for seed in seeds]
    if not resume:
        _refuse_taken(out_dir, members)
    jobs = [(seed, member,
             dataclasses.replace(config, train=dataclasses.replace(config.train, seed=seed)),
             resume and (member / LAST_FILE).exists())
            for seed, member in zip(seeds, members, strict=True)]
    remove_stale_temporaries(out_dir, (ENSEMBLE_FILE,))
    options: _MemberOptions = {'frames': frames, 'data_path': data_path,
                               'command_line': command_line}
    workers = capped_workers(workers, len(jobs), tasks_name='ensemble members')
    if workers == 1:
        results = _train_members_here(tracks, jobs, options, progress)
    else:
        results = _train_members_in_processes(tracks, jobs, workers, options, progress)
    names = [member_name(seed) for seed in seeds]
    atomic_write_text(out_dir / ENSEMBLE_FILE, yaml.safe_dump({'members': names},
                                                              default_flow_style=None))
    return [results[seed] for seed in seeds]


def _check_seeds_and_workers(seeds: list[int], workers: int) -> None:
    """Raise ConfigError unless ``seeds`` are distinct valid seeds and ``workers >= 1``."""
    require(bool(seeds) and all(isinstance(s, int) and not isinstance(s, bool)
                                and 0 <= s <= SEED_MAX for s in seeds)
            and len(set(seeds)) == len(seeds),
            'seeds', seeds, f'a non-empty list of distinct integers from 0 to {SEED_MAX}')
    require(isinstance(workers, int) and not isinstance(workers, bool) and workers >= 1,
            'workers', workers, 'an integer >= 1')


def _refuse_taken(out_dir: Path, members: list[Path]) -> None:
    """Raise UavPredictError if ``out_dir`` already holds an ensemble or a member run."""
    taken = [str(m) for m in members if (m / LAST_FILE).exists()]
    if (out_dir / ENSEMBLE_FILE).exists() or taken:
        msg = (f'{out_dir} already holds an ensemble or member runs '
               f'({", ".join(taken) or ENSEMBLE_FILE}); pass --resume or choose another '
               '--out')
        raise UavPredictError(msg)


def _train_members_here(tracks: Sequence[np.ndarray],
                        jobs: list[tuple[int, Path, RunConfig, bool]], options: _MemberOptions,
                        progress: bool) -> dict[int, TrainResult]:
    """:func:`train` for each job, one after another in this process."""
    results: dict[int, TrainResult] = {}
    for seed, member, member_config, member_resume in jobs:
        LOG.info('member %s', member_name(seed))
        try:
            results[seed] = train(tracks, member_config, member, resume=member_resume,
                                  progress=progress, **options)
        except Exception as exc:
            msg = f'ensemble member {member_name(seed)} failed: {exc}'
            raise UavPredictError(msg) from exc
    return results


class _MemberOptions(TypedDict):
    """The keyword arguments of :func:`train` that every member of an ensemble shares."""

    frames: ImageFrames | None
    data_path: str | None
    command_line: str | None


def _start_member(context: Any, tracks: Sequence[np.ndarray],
                  job: tuple[int, Path, RunConfig, bool], options: _MemberOptions,
                  running: dict[Any, tuple[int, Any]]) -> None:
    """Start the member process of ``job``, entered in ``running`` by its result pipe."""
    seed, member, member_config, member_resume = job
    reader, writer = context.Pipe(duplex=False)
    process = context.Process(
        target=_train_member, name=f'train-{member_name(seed)}', daemon=True,
        args=(writer, os.getpid(), tracks, member_config, member, member_resume, options))
    running[reader] = (seed, process)
    process.start()
    writer.close()


def _train_members_in_processes(tracks: Sequence[np.ndarray],
                                jobs: list[tuple[int, Path, RunConfig, bool]], workers: int,
                                options: _MemberOptions, progress: bool
                                ) -> dict[int, TrainResult]:
    """:func:`train` for each job, in up to ``workers`` spawned processes at a time.

    Spawned, not forked: a forked child inherits torch's thread pools and locks in whatever
    state the parent's threads left them. Each member process is bound to this one
    (:func:`uav_common.processes.bind_to_parent`): it dies when this process dies (SIGKILL,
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
                    _start_member(context, tracks, queued.pop(0), options, running)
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


def write_experts(model_dir: str | Path, experts: dict[str, list[str]], *,
                  overwrite: bool = False) -> Path:
    """Write ``model_dir/ensemble.yaml`` grouping trained models into named experts, which
    online self-scoring weighs against each other and the filter per camera and track (see
    :mod:`uav_predict.predictors.rnn_mdn`).

    Args:
        model_dir: The ensemble's folder (it must exist).
        experts: Expert name -> member folders, relative to ``model_dir`` (each a finished
            single model, see :func:`~uav_predict.predictors.rnn_mdn.load_predictor`).
        overwrite: Replace an existing ``ensemble.yaml`` (such as the one ``train --seeds``
            wrote); without it one is refused.

    Returns:
        The file written.

    Raises:
        UavPredictError: If the folder is missing, an ``ensemble.yaml`` is there without
            ``overwrite``, or the experts do not load as one ensemble (a missing, unfinished or
            incompatible member, a member in two experts); nothing is written then.
    """
    folder = Path(model_dir)
    if not folder.is_dir():
        msg = f'model folder {folder} does not exist'
        raise UavPredictError(msg)
    target = folder / ENSEMBLE_FILE
    if target.exists() and not overwrite:
        msg = f'{target} exists; pass --overwrite to replace it'
        raise UavPredictError(msg)
    spec = {'members': [m for group in experts.values() for m in group],
            'experts': {name: list(group) for name, group in experts.items()}}
    # load it as the loader will: what cannot load is not written
    ensemble_from_spec(target, spec)
    return atomic_write_text(target, yaml.safe_dump(spec, default_flow_style=None,
                                                    sort_keys=False))
