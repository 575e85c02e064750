"""What the synthesis pipeline is told and what it answers: configs, rejections, results.

:class:`SynthConfig` holds the whole generator configuration; its defaults are the shipped
recipe, config/defaults/synth.yaml (a test compares the two). The paper's own settings are
config/paper/synth.yaml.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from uav_common.configuration import require
from uav_synth.errors import UavSynthError
from uav_synth.records import RecordArrays
from uav_synth.scene_config import CameraConfig, TrajectoryConfig

REJECTION_REASONS = ('solver_failed', 'too_short', 'too_long', 'non_finite', 'behind_camera',
                     'left_image', 'pixel_step', 'infeasible_flight', 'below_ground')
OUTSIDE_POLICIES = ('reject', 'longest_run')
# plan: the planned trajectory is the flight (paper); pd: a PD-controlled quadrotor flies it
# (uav_synth.flight, imported only when used).
FLIGHT_MODES = ('plan', 'pd')
# Simulation rate of generated pd flights. bench_flight.py compares 500 Hz with 200 Hz on
# generated plans: the flown tracks differ by well under a millimetre, far below a pixel at
# the 10-30 m frustum depths, while 200 Hz costs 2.5x less.
PD_FLIGHT_RATE_HZ = 200.0


class GenerationError(UavSynthError):
    """A generation run that cannot reach the requested count (nearly everything rejected)."""


@dataclass(frozen=True)
class ChecksConfig:
    """Sanity checks and abort criteria of one candidate.

    Attributes:
        min_frames: Fewest frames a kept track may have (8 observed + 12 future = 20).
        max_frames: Most frames a kept track may have.
        max_step_px: Largest allowed image displacement between consecutive frames, px.
        outside: ``reject`` a candidate with any frame behind the camera or outside the image,
            or keep its ``longest_run`` of consecutive visible frames.
        min_altitude_m: If set, reject flights whose kept part dips below this world z
            (the lower frustum reaches under the ground for low inclinations; the default
            keeps them, as the paper does).
    """

    min_frames: int = 20
    max_frames: int = 4000
    max_step_px: float = 150.0
    outside: str = 'longest_run'
    min_altitude_m: float | None = None

    def __post_init__(self) -> None:
        require(self.min_altitude_m is None or bool(np.isfinite(self.min_altitude_m)),
                'checks.min_altitude_m', self.min_altitude_m, 'null or a finite number')
        require(int(self.min_frames) == self.min_frames and self.min_frames >= 2,
                'checks.min_frames', self.min_frames, 'an integer >= 2')
        require(int(self.max_frames) == self.max_frames and self.max_frames >= self.min_frames,
                'checks.max_frames', self.max_frames, f'an integer >= min_frames='
                f'{self.min_frames}')
        require(bool(np.isfinite(self.max_step_px)) and self.max_step_px > 0,
                'checks.max_step_px', self.max_step_px, 'positive')
        require(self.outside in OUTSIDE_POLICIES, 'checks.outside', self.outside,
                f'one of {", ".join(OUTSIDE_POLICIES)}')
        object.__setattr__(self, 'min_frames', int(self.min_frames))
        object.__setattr__(self, 'max_frames', int(self.max_frames))


@dataclass(frozen=True)
class SynthConfig:
    """The whole generator configuration (defaults: config/defaults/synth.yaml).

    Attributes:
        camera: Camera intrinsics, pose distribution, frustum and motion.
        trajectory: Waypoints, timing, frame rate and boundary conditions.
        checks: Sanity checks and abort criteria.
        flight: One of :data:`FLIGHT_MODES`.
    """

    camera: CameraConfig = field(default_factory=CameraConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    checks: ChecksConfig = field(default_factory=ChecksConfig)
    flight: str = 'plan'

    def __post_init__(self) -> None:
        require(self.flight in FLIGHT_MODES, 'flight', self.flight,
                f'one of {", ".join(FLIGHT_MODES)}')


@dataclass(frozen=True)
class Rejection:
    """A candidate that failed a check; ``index`` and ``seed`` reproduce it."""

    index: int
    seed: int
    reason: str
    detail: str = ''


@dataclass
class GenerationResult:
    """What :func:`uav_synth.pipeline.generate` produced.

    Attributes:
        records: The accepted trajectories, ordered by candidate index (a sequence of
            TrajectoryRecord, held as the dataset's flat arrays).
        candidates: Candidates examined up to the last accepted one.
        rejections: Count per reason among those candidates.
        solver_failures: ``'index=.. seed=..: message'`` of the first few solver failures.
    """

    records: RecordArrays
    candidates: int
    rejections: dict[str, int]
    solver_failures: list[str] = field(default_factory=list)

    def metadata(self, seed: int) -> dict[str, Any]:
        """Generation statistics for the dataset manifest (no wall-clock values)."""
        return {'seed': int(seed), 'accepted': len(self.records),
                'candidates': int(self.candidates),
                'rejections': {k: int(v) for k, v in sorted(self.rejections.items())},
                'solver_failures': list(self.solver_failures)}
