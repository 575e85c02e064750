"""Label styles: how an exact image track becomes the labels an annotator or a tool would write.

A style turns one exact track ``track_uv: [F, 2] px`` (image frame, one row per video frame at
``fps``) and its box sizes ``box_wh_px: [F, 2] px`` into a :class:`LabelTrack` of the same
length: ``exact``, ``rounded``, ``held``, ``fps_converted``, ``keyframed``, ``slow`` and
``detected`` (:data:`uav_common.label_styles.STYLES`; docs/LABEL_STYLES.md says what each
does). Each style is one ``label_<style>`` function with its parameters in a frozen dataclass;
the parameters that vary from track to track are drawn inside it from the
``numpy.random.Generator`` it is given, so a track's labels are reproducible from a seed. The
arithmetic shared with the training augmentation (rounding, holding, slowing) is the one
implementation in :mod:`uav_common.label_styles`.

Styles compose: ``slow+held`` (:data:`COMPOSE`) applies ``slow`` and then ``held`` to its
output, each part drawing its own parameters, in order. Every style's parameters and the
mixture weights are in :mod:`uav_synth.label_style_config`; :func:`label_track` applies a
named style or the ``mixture``, and :func:`measure_style_evidence` measures what a
style leaves in a label track (zero steps, integer and half-integer coordinates, median step).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any, Protocol

import numpy as np

from uav_common.configuration import require
from uav_common.errors import ConfigError
from uav_common.label_styles import (
    STYLES,
    held_frames,
    hold_labels,
    round_labels,
    scale_motion,
    slow_factor,
    step_lengths,
)
from uav_common.noise import ar1_filter
from uav_synth.label_style_config import (
    DetectedStyle,
    ExactStyle,
    FpsConversionStyle,
    HeldStyle,
    KeyframeStyle,
    LabelStyleConfig,
    MixtureWeights,
    RoundedStyle,
    SlowStyle,
)

MIXTURE = 'mixture'
"""The style name that draws one of :data:`STYLES` per track."""
COMPOSE = '+'
"""Joins styles applied one after the other (``slow+held``, see :func:`style_parts`)."""


@dataclass(frozen=True, eq=False)
class LabelTrack:
    """The labels of one track.

    Attributes:
        center_uv: ``[F, 2]`` px, labelled box centre per frame, image frame.
        box_wh_px: ``[F, 2]`` px, labelled box width and height per frame.
        style: The style that made them (one of :data:`STYLES`, or a composition such as
            ``slow+held``).
        parameters: The style parameters drawn for this track (``hold_probability``,
            ``source_fps``, ``interval_frames``, ``median_step_px`` and ``scale``,
            ``noise_fraction`` and ``correlation_frames``).
    """

    center_uv: np.ndarray
    box_wh_px: np.ndarray
    style: str
    parameters: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class StyleEvidence:
    """What a label style leaves in a track (see :func:`measure_style_evidence`).

    Attributes:
        zero_step_fraction: Fraction of steps (consecutive present frames) that do not move.
        integer_fraction: Fraction of coordinates (u and v of present frames) that are whole
            pixels.
        half_integer_fraction: Fraction of coordinates that are whole or half pixels.
        median_step_px: Median step length, px per frame (NaN without steps).
    """

    zero_step_fraction: float
    integer_fraction: float
    half_integer_fraction: float
    median_step_px: float


def _check_track(track_uv: np.ndarray, box_wh_px: np.ndarray | None) -> np.ndarray:
    track = np.asarray(track_uv, dtype=np.float64)
    if track.ndim != 2 or track.shape[1] != 2 or not np.all(np.isfinite(track)):
        msg = f'track_uv must be a finite [F, 2] array, got shape {track.shape}'
        raise ConfigError(msg)
    if box_wh_px is not None and np.shape(box_wh_px) != track.shape:
        msg = f'box_wh_px must have the shape of track_uv {track.shape}, got {np.shape(box_wh_px)}'
        raise ConfigError(msg)
    return track


def label_exact(track_uv: np.ndarray, box_wh_px: np.ndarray, style: ExactStyle,
                rng: np.random.Generator, *, fps: float) -> LabelTrack:
    """The exact track as float labels."""
    return LabelTrack(np.array(track_uv, dtype=np.float64),
                      np.array(box_wh_px, dtype=np.float64), 'exact')


def label_rounded(track_uv: np.ndarray, box_wh_px: np.ndarray, style: RoundedStyle,
                  rng: np.random.Generator, *, fps: float) -> LabelTrack:
    """Rounded labels, in ``style.rounding``: whole-pixel boxes (every centre coordinate
    within 0.5 px of the truth) or centres on the half-pixel grid (within 0.25 px)."""
    center, size = round_labels(track_uv, np.asarray(box_wh_px, dtype=np.float64),
                                rounding=style.rounding)
    assert size is not None  # box sizes in, box sizes out
    return LabelTrack(center, size, 'rounded')


def expected_zero_step_fraction(hold_probability: float, max_run_frames: int) -> float:
    """Long-run fraction of zero steps of :func:`label_held` for a moving track.

    A run has ``1 + n`` frames with ``P(n) = p^n (1 - p)`` for ``n < k - 1`` (the rest of the
    mass at ``n = k - 1``), so the fraction is ``E[n] / (1 + E[n])`` with
    ``E[n] = p (1 - p^(k-1)) / (1 - p)``.
    """
    p, k = float(hold_probability), int(max_run_frames)
    mean_holds = p * (1.0 - p ** (k - 1)) / (1.0 - p)
    return mean_holds / (1.0 + mean_holds)


def label_held(track_uv: np.ndarray, box_wh_px: np.ndarray, style: HeldStyle,
               rng: np.random.Generator, *, fps: float) -> LabelTrack:
    """Labels held over runs: a frame repeats the previous label with probability ``p``.

    Runs of identical labels never exceed ``max_run_frames`` frames (of a moving track).
    """
    track = np.asarray(track_uv, dtype=np.float64)
    frames = len(track)
    p = rng.uniform(*style.hold_probability)
    hold = rng.random(frames) < p  # [F] wish to repeat the previous label
    source = held_frames(hold[None], max_run=style.max_run_frames)[0]  # [F] frame shown
    return LabelTrack(track[source], np.asarray(box_wh_px, dtype=np.float64)[source], 'held',
                      {'hold_probability': float(p), 'max_run_frames': style.max_run_frames})


def source_frames(frames: int, source_fps: float, fps: float) -> np.ndarray:
    """``[frames]`` source frame index ``floor(t * source_fps / fps)`` of each output frame.

    Computed in exact rational arithmetic from the two rates (as given, in binary floating
    point), so a 25 -> 30 conversion repeats exactly every 5th source frame.
    """
    ratio = Fraction(source_fps) / Fraction(fps)
    t = np.arange(frames, dtype=object)
    return np.array([(k * ratio.numerator) // ratio.denominator for k in t], dtype=np.int64)


def duplicated_frames(frames: int, source_fps: float, fps: float) -> np.ndarray:
    """``[frames]`` bool: output frame ``t`` shows the same source frame as ``t - 1``."""
    source = source_frames(frames, source_fps, fps)
    duplicate = np.zeros(frames, dtype=bool)
    duplicate[1:] = source[1:] == source[:-1]
    return duplicate


def label_fps_converted(track_uv: np.ndarray, box_wh_px: np.ndarray, style: FpsConversionStyle,
                        rng: np.random.Generator, *, fps: float) -> LabelTrack:
    """Labels of a video converted from a lower source rate by repeating frames.

    Raises:
        ConfigError: If no ``source_fps`` option is below ``fps``.
    """
    options = [rate for rate in style.source_fps if rate < fps]
    if not options:
        msg = (f'fps_converted: no source_fps in {style.source_fps} is below the track rate '
               f'{fps:g} fps')
        raise ConfigError(msg)
    source_fps = options[int(rng.integers(len(options)))]
    track = np.asarray(track_uv, dtype=np.float64)
    frames = len(track)
    # The source frame's capture time as a (fractional) output frame index.
    at = source_frames(frames, source_fps, fps) * (fps / source_fps)  # [F]
    index = np.arange(frames)
    centre = np.stack([np.interp(at, index, track[:, j]) for j in range(2)], axis=1)
    boxes = np.asarray(box_wh_px, dtype=np.float64)
    size = np.stack([np.interp(at, index, boxes[:, j]) for j in range(2)], axis=1)
    # a repeated frame carries the label of the frame it repeats, bit for bit
    duplicate = duplicated_frames(frames, source_fps, fps)[None]  # [1, F]
    return LabelTrack(hold_labels(centre[None], duplicate)[0],
                      hold_labels(size[None], duplicate)[0], 'fps_converted',
                      {'source_fps': float(source_fps)})


def keyframe_mask(frames: int, interval_frames: int) -> np.ndarray:
    """``[frames]`` bool: key frames ``0, n, 2n, ...`` and the last frame."""
    key = np.arange(frames) % interval_frames == 0
    key[-1] = True
    return key


def interpolate_between_keyframes(values: np.ndarray, key: np.ndarray) -> np.ndarray:
    """``[F, D]`` values linearly interpolated between the key frames ``key [F]`` bool.

    The first and last frames must be key frames; key frames keep their values.
    """
    index = np.arange(len(values))
    keys = np.flatnonzero(key)
    out = np.stack([np.interp(index, keys, values[keys, j]) for j in range(values.shape[1])],
                   axis=1)
    out[keys] = values[keys]
    return out


def label_keyframed(track_uv: np.ndarray, box_wh_px: np.ndarray, style: KeyframeStyle,
                    rng: np.random.Generator, *, fps: float) -> LabelTrack:
    """Labels equal to the truth at key frames every ``n`` frames, linear in between."""
    track = np.asarray(track_uv, dtype=np.float64)
    low, high = style.interval_frames
    interval = int(rng.integers(low, high + 1))
    key = keyframe_mask(len(track), interval)
    return LabelTrack(interpolate_between_keyframes(track, key),
                      interpolate_between_keyframes(np.asarray(box_wh_px, np.float64), key),
                      'keyframed', {'interval_frames': interval})


def label_slow(track_uv: np.ndarray, box_wh_px: np.ndarray, style: SlowStyle,
               rng: np.random.Generator, *, fps: float) -> LabelTrack:
    """The track scaled about its first point so that its median step is ``m`` (or less).

    ``m`` is log-uniform in ``median_step_px``; the scale is ``min(1, m / median step)``, so a
    track already slower than ``m`` (or standing still) is unchanged.
    """
    track = np.asarray(track_uv, dtype=np.float64)
    low, high = style.median_step_px
    target = math.exp(rng.uniform(math.log(low), math.log(high)))
    scale = slow_factor(track[None], np.array([target]))  # [1]
    return LabelTrack(scale_motion(track[None], scale)[0],
                      np.array(box_wh_px, dtype=np.float64), 'slow',
                      {'median_step_px': target, 'scale': float(scale[0])})


def label_detected(track_uv: np.ndarray, box_wh_px: np.ndarray, style: DetectedStyle,
                   rng: np.random.Generator, *, fps: float) -> LabelTrack:
    """A precise detector's boxes: the centre off the truth by ``f * size`` times a unit AR(1)
    series per axis (see the module docstring); box sizes as given."""
    track = np.asarray(track_uv, dtype=np.float64)
    boxes = np.asarray(box_wh_px, dtype=np.float64)
    low, high = style.noise_fraction
    fraction = math.exp(rng.uniform(math.log(low), math.log(high)))
    tau = float(rng.uniform(*style.correlation_frames))
    phi = math.exp(-1.0 / tau) if tau > 0 else 0.0
    error = ar1_filter(rng.standard_normal((1, len(track), 2)), np.array([phi]))[0]
    return LabelTrack(track + fraction * boxes * error, boxes.copy(), 'detected',
                      {'noise_fraction': fraction, 'correlation_frames': tau})


class _Labeller(Protocol):
    """The shape of the ``label_*`` functions; ``style`` is the style's own parameters."""

    def __call__(self, track_uv: np.ndarray, box_wh_px: np.ndarray, style: Any,
                 rng: np.random.Generator, *, fps: float) -> LabelTrack: ...


_LABELLERS: dict[str, _Labeller] = {
    'exact': label_exact,
    'rounded': label_rounded,
    'held': label_held,
    'fps_converted': label_fps_converted,
    'keyframed': label_keyframed,
    'slow': label_slow,
    'detected': label_detected,
}


def style_parts(name: str) -> tuple[str, ...]:
    """The styles of ``name``: one of :data:`STYLES`, or several joined by ``+`` (a
    composition, applied left to right: ``slow+held`` slows the track, then holds labels).

    Raises:
        ConfigError: For an unknown style, ``mixture`` inside a composition or a style named
            twice.
    """
    parts = tuple(name.split(COMPOSE)) if isinstance(name, str) else (name,)
    unknown = [p for p in parts if p not in STYLES]
    if unknown or len(set(parts)) != len(parts):
        what = (f'unknown label style {unknown[0]!r}' if unknown
                else f'label style {name!r} names a style twice')
        msg = (f'{what} (expected one of {", ".join((*STYLES, MIXTURE))}, or styles joined '
               f'by {COMPOSE!r} such as slow+held)')
        raise ConfigError(msg)
    return parts


def check_style_name(name: str) -> str:
    """``name`` if it is ``mixture``, one of :data:`STYLES` or a composition of them
    (:func:`style_parts`); else a one-line ConfigError."""
    if name != MIXTURE:
        style_parts(name)
    return name


def draw_style(rng: np.random.Generator, weights: MixtureWeights) -> str:
    """One of :data:`STYLES`, with probability proportional to its weight."""
    return STYLES[int(rng.choice(len(STYLES), p=weights.probabilities()))]


def label_track(track_uv: np.ndarray, rng: np.random.Generator, *, fps: float,
                style: str = MIXTURE, config: LabelStyleConfig | None = None,
                box_wh_px: np.ndarray | None = None) -> LabelTrack:
    """Labels of one exact track in a named style, or in a style drawn from the mixture.

    Args:
        track_uv: ``[F, 2]`` px, exact image positions, image frame, one row per frame.
        rng: Draws the mixture's style (first, for ``mixture`` only) and the style's
            per-track parameters.
        fps: Frame rate of the track, frames per second.
        style: One of :data:`STYLES`, several joined by ``+`` (applied left to right, with
            the parameters of each) or ``mixture``.
        config: Style parameters and mixture weights (default :class:`LabelStyleConfig`).
        box_wh_px: ``[F, 2]`` px box sizes; default: a constant square box per track, of an
            integer size drawn in ``config.rounded.box_px``.

    Raises:
        ConfigError: For an unknown style, a track that is not a finite ``[F, 2]`` array or a
            rate that a style cannot work with.
    """
    config = config or LabelStyleConfig()
    check_style_name(style)
    track = _check_track(track_uv, box_wh_px)
    require(isinstance(fps, int | float) and math.isfinite(fps) and fps > 0, 'fps', fps,
            'a positive frame rate')
    name = draw_style(rng, config.weights) if style == MIXTURE else style
    if box_wh_px is None:
        size = float(rng.integers(config.rounded.box_px[0], config.rounded.box_px[1] + 1))
        box_wh_px = np.full(track.shape, size)
    if len(track) == 0:
        return LabelTrack(track.copy(), np.array(box_wh_px, dtype=np.float64), name)
    labels = LabelTrack(track, np.asarray(box_wh_px, dtype=np.float64), name)
    parameters: dict[str, float] = {}
    for part in style_parts(name):
        labels = _LABELLERS[part](labels.center_uv, labels.box_wh_px, getattr(config, part),
                                  rng, fps=float(fps))
        parameters.update(labels.parameters)
    return LabelTrack(labels.center_uv, labels.box_wh_px, name, parameters)


def measure_style_evidence(track_uv: np.ndarray) -> StyleEvidence:
    """The evidence of a label style in ``track_uv [F, 2]`` px (NaN rows = absent frames).

    Steps are taken between consecutive frames that are both present; a step is zero when
    both coordinates are equal. Coordinates count as integer or half-integer within 1e-9 px.
    """
    track = np.asarray(track_uv, dtype=np.float64)
    present = np.all(np.isfinite(track), axis=1)
    coordinates = track[present].ravel()
    steps = step_lengths(track) if len(track) > 1 else np.empty(0)
    steps = steps[np.isfinite(steps)]

    def fraction(mask: np.ndarray) -> float:
        return float(np.mean(mask)) if mask.size else math.nan

    return StyleEvidence(
        zero_step_fraction=fraction(steps == 0.0),
        integer_fraction=fraction(np.abs(coordinates - np.round(coordinates)) <= 1e-9),
        half_integer_fraction=fraction(
            np.abs(2 * coordinates - np.round(2 * coordinates)) <= 2e-9),
        median_step_px=float(np.median(steps)) if steps.size else math.nan)


