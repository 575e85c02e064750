"""Label style parameters: one frozen dataclass per style, and the mixture weights.

Each style of :mod:`uav_synth.label_styles` has its parameters here (``RoundedStyle``,
``HeldStyle``, ...), checked when built, naming the field of a bad value; the ranges in them
are what is drawn per track. :class:`LabelStyleConfig` holds all of them and the
``mixture``'s :class:`MixtureWeights`; :func:`with_weights` replaces some weights.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from uav_common.configuration import require
from uav_common.label_styles import (
    ROUNDINGS,
    STYLES,
)


def _is_pair(value: object) -> bool:
    return (isinstance(value, tuple) and len(value) == 2
            and all(isinstance(v, int | float) and not isinstance(v, bool)
                    and math.isfinite(v) for v in value))


@dataclass(frozen=True)
class ExactStyle:
    """Exact float labels (no parameters)."""


@dataclass(frozen=True)
class RoundedStyle:
    """Rounded labels (:func:`uav_common.label_styles.round_labels`).

    Attributes:
        box_px: ``(low, high)`` integer box size, px, drawn per track (uniform, inclusive)
            when the caller gives no box sizes.
        rounding: ``corners`` (whole-pixel boxes: integer corners and sizes) or
            ``centre_half_px`` (centres on the half-pixel grid, sizes kept).
    """

    box_px: tuple[int, int] = (2, 40)
    rounding: str = 'corners'

    def __post_init__(self) -> None:
        require(_is_pair(self.box_px) and all(isinstance(v, int) for v in self.box_px)
                and 1 <= self.box_px[0] <= self.box_px[1], 'box_px', self.box_px,
                'integers 1 <= low <= high (px)')
        require(self.rounding in ROUNDINGS, 'rounding', self.rounding,
                f'one of {", ".join(ROUNDINGS)}')


@dataclass(frozen=True)
class HeldStyle:
    """Labels held (repeated) over runs of frames.

    Attributes:
        hold_probability: ``(low, high)`` of the per-track probability ``p`` that a frame
            repeats the previous label, uniform.
        max_run_frames: Longest run of identical labels, frames (``k``; 1 = never held).
    """

    hold_probability: tuple[float, float] = (0.15, 0.65)
    max_run_frames: int = 6

    def __post_init__(self) -> None:
        require(_is_pair(self.hold_probability)
                and 0.0 <= self.hold_probability[0] <= self.hold_probability[1] < 1.0,
                'hold_probability', self.hold_probability, '0 <= low <= high < 1')
        require(isinstance(self.max_run_frames, int) and not isinstance(self.max_run_frames, bool)
                and self.max_run_frames >= 1, 'max_run_frames', self.max_run_frames,
                'an integer >= 1 (frames)')


@dataclass(frozen=True)
class FpsConversionStyle:
    """Frames duplicated by a frame-rate conversion from a lower source rate.

    Attributes:
        source_fps: Source frame rates, frames per second; per track one of those below the
            track's ``fps`` is drawn (uniformly).
    """

    source_fps: tuple[float, ...] = (15.0, 20.0, 24.0, 25.0)

    def __post_init__(self) -> None:
        require(isinstance(self.source_fps, tuple) and len(self.source_fps) >= 1
                and all(isinstance(v, int | float) and not isinstance(v, bool)
                        and math.isfinite(v) and v > 0 for v in self.source_fps),
                'source_fps', self.source_fps, 'one or more positive frame rates')


@dataclass(frozen=True)
class KeyframeStyle:
    """Labels interpolated linearly between key frames.

    Attributes:
        interval_frames: ``(low, high)`` frames between key frames, integers, uniform
            (inclusive).
    """

    interval_frames: tuple[int, int] = (3, 10)

    def __post_init__(self) -> None:
        require(_is_pair(self.interval_frames)
                and all(isinstance(v, int) for v in self.interval_frames)
                and 1 <= self.interval_frames[0] <= self.interval_frames[1], 'interval_frames',
                self.interval_frames, 'integers 1 <= low <= high (frames)')


@dataclass(frozen=True)
class SlowStyle:
    """Motion scaled down to a small median step.

    Attributes:
        median_step_px: ``(low, high)`` of the target median step, px per frame, log-uniform.
    """

    median_step_px: tuple[float, float] = (0.2, 2.0)

    def __post_init__(self) -> None:
        require(_is_pair(self.median_step_px)
                and 0.0 < self.median_step_px[0] <= self.median_step_px[1], 'median_step_px',
                self.median_step_px, '0 < low <= high (px per frame)')


@dataclass(frozen=True)
class DetectedStyle:
    """A precise detector's boxes: a small, slowly changing error of the centre.

    Attributes:
        noise_fraction: ``(low, high)`` of the per-track error ``f``, a fraction of the box
            size (standard deviation per axis), log-uniform.
        correlation_frames: ``(low, high)`` of the per-track time constant of the error,
            frames, uniform (0 = independent from frame to frame).
    """

    noise_fraction: tuple[float, float] = (0.01, 0.05)
    correlation_frames: tuple[float, float] = (0.0, 4.0)

    def __post_init__(self) -> None:
        require(_is_pair(self.noise_fraction)
                and 0.0 < self.noise_fraction[0] <= self.noise_fraction[1], 'noise_fraction',
                self.noise_fraction, '0 < low <= high (fraction of the box size)')
        require(_is_pair(self.correlation_frames)
                and 0.0 <= self.correlation_frames[0] <= self.correlation_frames[1],
                'correlation_frames', self.correlation_frames, '0 <= low <= high (frames)')


@dataclass(frozen=True)
class MixtureWeights:
    """Relative weights of the styles in the ``mixture`` (non-negative, not all zero)."""

    exact: float = 1.0
    rounded: float = 1.0
    held: float = 1.0
    fps_converted: float = 1.0
    keyframed: float = 1.0
    slow: float = 1.0
    detected: float = 1.0

    def __post_init__(self) -> None:
        for name in STYLES:
            value = getattr(self, name)
            require(isinstance(value, int | float) and not isinstance(value, bool)
                    and math.isfinite(value) and value >= 0, name, value,
                    'a finite weight >= 0')
        total = sum(getattr(self, name) for name in STYLES)
        require(total > 0, 'exact', self.exact, 'part of weights that are not all zero')

    def probabilities(self) -> np.ndarray:
        """``[len(STYLES)]`` probabilities in the order of :data:`STYLES`."""
        weights = np.array([float(getattr(self, name)) for name in STYLES])
        return weights / weights.sum()


@dataclass(frozen=True)
class LabelStyleConfig:
    """Every style's parameters and the mixture weights."""

    exact: ExactStyle = field(default_factory=ExactStyle)
    rounded: RoundedStyle = field(default_factory=RoundedStyle)
    held: HeldStyle = field(default_factory=HeldStyle)
    fps_converted: FpsConversionStyle = field(default_factory=FpsConversionStyle)
    keyframed: KeyframeStyle = field(default_factory=KeyframeStyle)
    slow: SlowStyle = field(default_factory=SlowStyle)
    detected: DetectedStyle = field(default_factory=DetectedStyle)
    weights: MixtureWeights = field(default_factory=MixtureWeights)


def with_weights(config: LabelStyleConfig, **weights: float) -> LabelStyleConfig:
    """``config`` with some mixture weights replaced (``with_weights(c, exact=0)``)."""
    return dataclasses.replace(config, weights=dataclasses.replace(config.weights, **weights))
