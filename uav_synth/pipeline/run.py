"""A synthesis run: ``count`` accepted trajectories from chunks of candidates on workers.

:func:`generate` asks for consecutive chunks of candidates (:func:`generate_chunk`, each one
batch of :mod:`uav_synth.pipeline.batch`), computed in this process or by worker processes
that die with their parent, and accepts candidates in index order until it has ``count`` or
gives up after ``max_candidates``. An optional output budget refuses a count that cannot fit.

Reproducibility: candidate ``i`` of a run with seed ``s`` always draws from
``SeedSequence([s, i])``, every stage is per candidate, and :func:`generate` accepts
candidates in index order, so the accepted set and its bytes do not depend on the worker
count, the chunking or the batch composition.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections import Counter
from collections.abc import Callable, Generator, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from tqdm import tqdm

from uav_common.configuration import require
from uav_common.limits import SEED_MAX, capped_workers
from uav_common.processes import bind_to_parent, kill_processes
from uav_synth.camera_motion import import_motion_models
from uav_synth.pipeline.batch import Outcomes, run_batch
from uav_synth.pipeline.budget import (
    MEASURE_AFTER,
    OutputBudget,
    records_bytes,
    smallest_trajectory_bytes,
)
from uav_synth.pipeline.config import (
    GenerationError,
    GenerationResult,
    Rejection,
    SynthConfig,
)
from uav_synth.records import RecordArrays

logger = logging.getLogger(__name__)

# Candidates per task sent to a worker: large enough to amortise the per-group numpy calls (a
# third of the time at 256), small enough that a small run does not wait long for its last
# chunk (the chunks still running once a run has what it needs are killed).
CHUNK_SIZE = 1024


def generate_chunk(config: SynthConfig, seed: int, start: int, stop: int
                   ) -> tuple[Outcomes, RecordArrays]:
    """:func:`run_batch` of candidates ``start .. stop - 1``, the unit of work of a worker
    (the records travel as a few flat arrays, cheap to pickle)."""
    return run_batch(config, seed, range(start, stop))


def _chunk_bounds(chunk_size: int) -> Iterator[tuple[int, int]]:
    """Consecutive ``[start, stop)`` candidate ranges, growing from 16 up to ``chunk_size``.

    Small first chunks keep small runs from computing far more candidates than they need;
    the bounds do not affect the result, only how the work is cut.
    """
    start, size = 0, min(16, chunk_size)
    while True:
        yield start, start + size
        start += size
        size = min(2 * size, chunk_size)


_BLAS_LIMIT: Any = None  # keeps the worker's threadpoolctl limit alive


def _init_worker(parent_pid: int) -> None:
    """Tie a worker process to its parent and pin BLAS/OpenMP to one thread.

    The worker dies with the parent (SIGKILL, SIGTERM or SIGINT of the parent) and ignores
    SIGINT itself: :func:`uav_common.processes.bind_to_parent`.

    The batched solves are many small LAPACK calls; with several workers a multi-threaded
    BLAS oversubscribes the cores (2 workers were slower than 1). A forked worker has
    already loaded OpenBLAS, so the environment variables only reach libraries loaded later
    (and spawned children); threadpoolctl changes the loaded library's thread count.
    """
    global _BLAS_LIMIT
    bind_to_parent(parent_pid)
    for name in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
        os.environ[name] = '1'
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # optional: without it only later-loaded libraries are pinned
        logger.debug('threadpoolctl not installed: BLAS threads of the worker not limited')
        return
    _BLAS_LIMIT = threadpool_limits(limits=1)


def _kill_pool(pool: ProcessPoolExecutor) -> None:
    """Stop ``pool`` now: cancel its queued tasks and SIGKILL its workers mid-task.

    For an interrupted run (Ctrl-C), which should not wait for the chunks in progress.
    ``ProcessPoolExecutor.shutdown`` cannot do this before Python 3.14 (``kill_workers``),
    hence the private attributes, each used only if present. After the workers are gone the
    parent's end of the result pipe is closed, so that the pool's manager thread sees the end
    of the pipe rather than waiting forever for the rest of a result a worker was killed
    while sending (the interpreter joins that thread at exit).
    """
    processes = list((getattr(pool, '_processes', None) or {}).values())
    results = getattr(pool, '_result_queue', None)
    pool.shutdown(wait=False, cancel_futures=True)
    kill_processes(processes)
    writer = getattr(results, '_writer', None)
    if writer is not None:
        with contextlib.suppress(OSError):
            writer.close()
    # Let the manager thread finish closing the pool's pipes now: the interpreter's exit hook
    # wakes it through one of them, and racing its close gives an EBADF traceback at exit.
    manager = getattr(pool, '_executor_manager_thread', None)
    if manager is not None:
        manager.join(timeout=5.0)


def _chunks(config: SynthConfig, seed: int, workers: int, chunk_size: int
            ) -> Generator[tuple[Outcomes, RecordArrays], None, None]:
    """Results of consecutive chunks in index order, computed by ``workers`` processes.

    Closing the generator (a finished run, which needs no more chunks) or an exception thrown
    into it (an interrupted run, see :func:`generate`) kills the workers at once.
    """
    bounds = _chunk_bounds(chunk_size)
    if workers <= 1:
        for start, stop in bounds:
            yield generate_chunk(config, seed, start, stop)
        return
    pool = ProcessPoolExecutor(max_workers=workers, initializer=_init_worker,
                               initargs=(os.getpid(),))
    pending: list[Future[tuple[Outcomes, RecordArrays]]] = []
    try:
        while True:
            # Keep a few chunks per worker queued so no worker idles between results.
            while len(pending) < 2 * workers:
                start, stop = next(bounds)
                pending.append(pool.submit(generate_chunk, config, seed, start, stop))
            yield pending.pop(0).result()
    except BaseException:  # GeneratorExit: the run has what it needs, the rest is unwanted
        _kill_pool(pool)
        raise


@contextlib.contextmanager
def _stopped_on_error(stream: Generator[Any, None, None]) -> Iterator[None]:
    """On an exception in the block (Ctrl-C while records are handled), throw it into the
    suspended ``stream`` first, so that it kills its workers instead of waiting for them."""
    try:
        yield
    except BaseException as exc:
        with contextlib.suppress(BaseException):
            stream.throw(exc)
        raise


def _check_flight_model(mode: str) -> None:
    try:
        import uav_synth.flight  # noqa: F401
    except ImportError as exc:
        msg = f'flight={mode!r} needs uav_synth.flight, which is not available ({exc})'
        raise GenerationError(msg) from exc


def _check_before_work(config: SynthConfig, count: int, budget: OutputBudget | None) -> None:
    """Refuse a run that cannot succeed, and load what workers need, before any candidate."""
    if budget is not None:
        budget.check(count, smallest_trajectory_bytes(config), estimate='at least',
                     basis=f'{config.checks.min_frames} frames, two waypoints')
    if config.flight != 'plan':
        _check_flight_model(config.flight)  # fail before starting workers
    import_motion_models(config.camera.motion)  # before the workers fork, not mid-run


@dataclass
class _Tally:
    """The candidates of a run judged so far, in index order, and why rejected ones failed."""

    count: int  # accepted trajectories wanted
    limit: int  # candidates to judge at most
    accepted: int = 0
    candidates: int = 0
    reasons: Counter[str] = field(default_factory=Counter)
    failures: list[str] = field(default_factory=list)  # the first solver failures' details

    @property
    def done(self) -> bool:
        return self.candidates >= self.limit or self.accepted == self.count

    def take(self, outcomes: Outcomes, on_accept: Callable[[int], None] | None) -> int:
        """Judge ``outcomes`` in order until done; how many accepted ones were taken (the
        first rows of the chunk's records)."""
        taken = 0
        for outcome in outcomes:
            if self.done:
                break
            self.candidates += 1
            if isinstance(outcome, Rejection):
                self.reasons[outcome.reason] += 1
                if outcome.reason == 'solver_failed' and len(self.failures) < 10:
                    self.failures.append(outcome.detail)
                continue
            taken += 1
            self.accepted += 1
            if on_accept is not None:
                on_accept(self.accepted)
        return taken


def generate(config: SynthConfig, count: int, seed: int, workers: int = 1, *,
             progress: bool = False, max_candidates: int | None = None,
             chunk_size: int = CHUNK_SIZE,
             on_accept: Callable[[int], None] | None = None,
             budget: OutputBudget | None = None) -> GenerationResult:
    """Generate ``count`` accepted trajectories (candidates ``0, 1, 2, ...`` in order).

    Args:
        config: The generator configuration.
        count: Accepted trajectories wanted.
        seed: The run's seed, ``0 .. 2**63 - 1`` (records store it as int64).
        workers: Worker processes (1 = in this process), cut to the usable cores and to
            ``count`` (one log line says so). The result does not depend on it.
        progress: Show a tqdm progress bar of accepted trajectories.
        max_candidates: Give up after this many candidates (default ``max(10000, 200 count)``).
        chunk_size: Candidates per task.
        on_accept: Called with the number accepted so far (for callers with their own UI).
        budget: If given, the room for the dataset: ``count`` is refused before any work if
            even its smallest trajectories cannot fit, and during the run once the mean size
            of the accepted ones says the whole count will not (see
            :mod:`uav_synth.pipeline.budget`).

    Raises:
        GenerationError: If fewer than ``count`` are accepted within ``max_candidates``, or
            ``count`` does not fit ``budget``.
    """
    require(int(count) == count and count >= 0, 'count', count, 'a non-negative integer')
    require(int(workers) == workers and workers >= 1, 'workers', workers, 'a positive integer')
    require(int(seed) == seed and 0 <= seed <= SEED_MAX, 'seed', seed,
            f'an integer from 0 to {SEED_MAX} (2**63 - 1)')
    limit = max_candidates if max_candidates is not None else max(10_000, 200 * count)
    if count == 0:
        return GenerationResult(RecordArrays.empty(), 0, {})
    _check_before_work(config, count, budget)
    workers = capped_workers(int(workers), count, tasks_name='trajectories')
    tally = _Tally(count, limit)
    parts: list[RecordArrays] = []
    held = 0  # bytes of the records in parts
    bar = tqdm(total=count, unit='traj', desc='generate', disable=not progress)
    stream = _chunks(config, int(seed), workers, chunk_size)
    with bar, contextlib.closing(stream), _stopped_on_error(stream):
        for outcomes, chunk in stream:
            taken = tally.take(outcomes, on_accept)
            parts.append(chunk if taken == len(chunk) else chunk.take(np.arange(taken)))
            held += records_bytes(parts[-1])
            bar.update(taken)
            if budget is not None and MEASURE_AFTER <= tally.accepted < count:
                budget.check(count, held / tally.accepted, estimate='about',
                             basis=f'the mean of the first {tally.accepted}')
            if tally.done:
                break
    records = RecordArrays.concatenate(parts)
    if len(records) < count:
        summary = ', '.join(f'{k}={v}' for k, v in tally.reasons.most_common())
        msg = (f'only {len(records)} of {count} trajectories accepted after {tally.candidates} '
               f'candidates (seed {seed}); rejections: {summary or "none"}')
        raise GenerationError(msg)
    return GenerationResult(records, tally.candidates, dict(tally.reasons), tally.failures)
