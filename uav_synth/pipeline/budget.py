"""Whether a generation run's dataset fits the free disk and the available memory.

A run keeps every accepted record in memory until the dataset is written
(:func:`uav_synth.dataset.write_dataset`), and the dataset file holds the same arrays
(:data:`uav_synth.records.FIELDS`). A count that cannot fit must fail at once, not after
minutes of generation and gigabytes of memory, so :func:`~uav_synth.pipeline.generate` checks
it twice against an :class:`OutputBudget`:

- before any work, with the smallest trajectory the config can accept
  (:func:`smallest_trajectory_bytes`: ``checks.min_frames`` frames, two waypoints): a count
  refused then cannot fit whatever is drawn;
- while running, once :data:`MEASURE_AFTER` trajectories are accepted, with the mean size of
  the trajectories accepted so far: the projection for the whole count.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uav_common.limits import available_memory_bytes, format_bytes, free_disk_bytes
from uav_synth.pipeline.config import GenerationError, SynthConfig
from uav_synth.records import FIELDS, RecordArrays

# Peak memory of a run per byte of its dataset: the records, their concatenation, the npz
# buffer and the bytes taken from it. Measured: 1.13 GB above the interpreter's own for the
# 270 MB dataset of 2,000 trajectories of the default config (4.2).
MEMORY_PER_DATASET_BYTE = 4
# Accepted trajectories whose mean size is trusted for the projection (frame counts vary
# tens of times between trajectories; the mean of 100 is within a few percent).
MEASURE_AFTER = 100


def _row_bytes(axis: str) -> int:
    """Bytes of one entry along ``axis`` summed over the arrays of the dataset format."""
    total = 0
    for dtype, trailing, along in FIELDS.values():
        if along == axis:
            total += np.dtype(dtype).itemsize * int(np.prod(trailing, dtype=np.int64))
    return total


def trajectory_bytes(config: SynthConfig, frames: int, waypoints: int, *,
                     moving_camera: bool) -> int:
    """Bytes one trajectory of ``frames`` frames and ``waypoints`` waypoints holds in memory
    and in the dataset file (one camera pose per frame for a ``moving_camera``, else one)."""
    planned = frames if config.flight != 'plan' else 0
    poses = frames if moving_camera else 1
    return (_row_bytes('record') + _row_bytes('offsets') + frames * _row_bytes('frame')
            + poses * _row_bytes('pose') + planned * _row_bytes('planned')
            + waypoints * _row_bytes('waypoint') + (waypoints - 1) * _row_bytes('segment'))


def smallest_trajectory_bytes(config: SynthConfig) -> int:
    """Bytes of the smallest trajectory ``config`` can accept: ``checks.min_frames`` frames,
    two waypoints, one camera pose unless the camera always moves."""
    motion = config.camera.motion
    always_moving = motion.mode not in ('static', 'mixed') or (
        motion.mode == 'mixed' and motion.mixture[0] == 0)
    return trajectory_bytes(config, config.checks.min_frames, 2, moving_camera=always_moving)


def records_bytes(records: RecordArrays) -> int:
    """Bytes the arrays of ``records`` hold."""
    return sum(int(a.nbytes) for a in records.arrays.values())


@dataclass(frozen=True)
class OutputBudget:
    """The room a run's dataset has: free bytes where it is written, memory available.

    Attributes:
        disk_bytes: Free bytes on the dataset's file system (None: not checked).
        disk_folder: The folder measured (the output's nearest existing ancestor).
        memory_bytes: Memory available to the run (None: not checked).
    """

    disk_bytes: int | None
    disk_folder: Path | None
    memory_bytes: int | None

    @classmethod
    def for_output(cls, out: str | Path) -> OutputBudget:
        """The room now for a dataset written at ``out``."""
        disk = free_disk_bytes(out)
        return cls(disk_bytes=None if disk is None else disk[0],
                   disk_folder=None if disk is None else disk[1],
                   memory_bytes=available_memory_bytes())

    def check(self, count: int, each_bytes: float, *, estimate: str, basis: str) -> None:
        """Raise unless ``count`` trajectories of ``each_bytes`` fit.

        Args:
            count: Trajectories wanted.
            each_bytes: Bytes per trajectory assumed.
            estimate: How ``each_bytes`` relates to the real size (``at least``, ``about``).
            basis: Where ``each_bytes`` comes from (``20 frames, two waypoints``).

        Raises:
            GenerationError: One line naming the count, the bytes needed and the room.
        """
        dataset = count * each_bytes
        memory = dataset * MEMORY_PER_DATASET_BYTE
        each = f'{format_bytes(each_bytes)} per trajectory: {basis}'
        if self.disk_bytes is not None and dataset > self.disk_bytes:
            msg = (f'count={count} does not fit: its dataset needs {estimate} '
                   f'{format_bytes(dataset)} ({each}), more than the '
                   f'{format_bytes(self.disk_bytes)} free on {self.disk_folder}')
        elif self.memory_bytes is not None and memory > self.memory_bytes:
            msg = (f'count={count} does not fit: generating it needs {estimate} '
                   f'{format_bytes(memory)} of memory ({MEMORY_PER_DATASET_BYTE} x its '
                   f'{format_bytes(dataset)} dataset; {each}), more than the '
                   f'{format_bytes(self.memory_bytes)} available')
        else:
            return
        raise GenerationError(msg)
