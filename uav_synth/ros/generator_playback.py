"""What the generator node plays, ROS-free: each target's (or UAV's) frame sequence
(:class:`TargetPlayback`: trajectories from :func:`uav_synth.pipeline.generate_one`, a NaN
frame after each) and the one camera that several UAVs share (:func:`shared_camera`,
:func:`pin_camera`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

import numpy as np

from uav_common.configuration import require
from uav_common.errors import ConfigError
from uav_synth.dataset import TrajectoryRecord
from uav_synth.pipeline import Rejection, SynthConfig, generate_one

LOG = logging.getLogger(__name__)
_NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class Frame:
    """One frame to publish for one target.

    Attributes:
        stamp_ns: Frame time on the node's timeline.
        uv_px: ``[2]`` pixels, NaN for the separator frame after a trajectory.
        point_world: ``[3]`` m ground truth, or None for the separator frame.
        record: The trajectory the frame belongs to.
        first: True on the first frame of a trajectory (markers are published then).
    """

    stamp_ns: int
    uv_px: np.ndarray
    point_world: np.ndarray | None
    record: TrajectoryRecord
    first: bool


class TargetPlayback:
    """The frame sequence of one target (pure, no ROS): trajectories then a NaN frame each.

    Args:
        synth: Scene configuration.
        seed: The run's seed.
        target: This target's number, ``0 .. targets - 1``.
        targets: How many targets share the candidate index sequence.
        count: Trajectories to play; 0 = forever.
        start_ns: Stamp of the first frame.
        max_rejections: Consecutive rejections after which :meth:`next_frame` raises.
    """

    def __init__(self, synth: SynthConfig, seed: int, target: int, targets: int, count: int,
                 start_ns: int, max_rejections: int = 1000) -> None:
        self.synth = synth
        self.seed = seed
        self.targets = targets
        self.count = count
        self.max_rejections = max_rejections
        self.played = 0
        self.rejected = 0
        self._next_index = target
        self._stamp_ns = start_ns
        self._record: TrajectoryRecord | None = None
        self._frame = 0

    @property
    def done(self) -> bool:
        """True after ``count`` trajectories (never for ``count = 0``)."""
        return self.count > 0 and self.played >= self.count and self._record is None

    @property
    def period_s(self) -> float:
        """Frame period of the current (or next) trajectory, seconds."""
        return 1.0 / self._record.fps if self._record is not None else 0.05

    def _load(self) -> TrajectoryRecord:
        for _ in range(self.max_rejections):
            index = self._next_index
            self._next_index += self.targets
            result = generate_one(self.synth, self.seed, index)
            if not isinstance(result, Rejection):
                return result
            self.rejected += 1
            LOG.debug('candidate %d rejected: %s', index, result.reason)
        msg = (f'{self.max_rejections} consecutive candidates rejected (last index '
               f'{self._next_index - self.targets}); the scene parameters admit no trajectory')
        raise ConfigError(msg)

    def next_frame(self) -> Frame | None:
        """The next frame, or None when done."""
        if self._record is None:
            if self.done:
                return None
            self._record = self._load()
            self._frame = 0
        record = self._record
        step_ns = round(_NS_PER_S / record.fps)
        stamp = self._stamp_ns
        self._stamp_ns += step_ns
        if self._frame < record.frames:
            k = self._frame
            self._frame += 1
            return Frame(stamp, record.track_uv[k], record.points_world[k], record, k == 0)
        # One frame past the end: the end of the target's track (docs/ROS_INTERFACE.md).
        self._record = None
        self.played += 1
        return Frame(stamp, np.array([math.nan, math.nan]), None, record, False)


#: The four draws that place the shared camera: height, inclination, heading, frame rate.
_CAMERA_STREAM = 1


def shared_camera(synth: SynthConfig, seed: int) -> tuple[float, float, float, float]:
    """``(height_m, inclination_deg, heading_deg, fps)`` of the camera that several UAVs
    share, drawn uniformly from the scene's ranges (its own random stream of ``seed``)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_CAMERA_STREAM,)))
    u = rng.random(4)
    ranges = (synth.camera.height_m, synth.camera.inclination_deg, synth.camera.heading_deg,
              synth.trajectory.fps)
    low, high = np.array(ranges, dtype=float).T
    height, inclination, heading, fps = (low + u * (high - low)).tolist()
    return height, inclination, heading, fps


def pin_camera(synth: SynthConfig, camera: tuple[float, float, float, float]) -> SynthConfig:
    """``synth`` with every candidate sampled in the one ``camera`` (see shared_camera);
    a moving camera is refused.

    Raises:
        ConfigError: If ``camera.motion.mode`` is not ``static``.
    """
    require(synth.camera.motion.mode == 'static', 'camera.motion.mode',
            synth.camera.motion.mode, 'static when several UAVs share one camera (uavs > 1)')
    height, inclination, heading, fps = camera
    return replace(synth,
                   camera=replace(synth.camera, height_m=(height, height),
                                  inclination_deg=(inclination, inclination),
                                  heading_deg=(heading, heading)),
                   trajectory=replace(synth.trajectory, fps=(fps, fps)))
