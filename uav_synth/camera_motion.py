"""Camera motion during a track: its sampled parameters and the pan/tilt they produce.

:func:`camera_motion_from_draws` maps a scene's eight motion draws to a :class:`CameraMotion`
(``mixed`` picks the mode with the eighth). The tracking camera follows the target through a
first-order lag (:func:`first_order_lag`); the ``ptz`` camera is an operator re-centring it in
discrete moves (:func:`operator_pan_tilt`). :meth:`uav_synth.scene.Scene.camera_rotations`
turns them into per-frame rotations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uav_synth.scene_config import MIXED_MODES, CameraMotionConfig


@dataclass(frozen=True)
class CameraMotion:
    """The sampled parameters of one track's camera motion (see CameraMotionConfig)."""

    mode: str = 'static'
    pan_amplitude_rad: float = 0.0
    tilt_amplitude_rad: float = 0.0
    pan_period_s: float = 1.0
    tilt_period_s: float = 1.0
    pan_phase_rad: float = 0.0
    tilt_phase_rad: float = 0.0
    lag_s: float = 1.0
    deadzone_rad: float = 0.0
    recentre_rad: float = 0.0
    rate_rad_s: float = 0.0
    rate_lag_s: float = 0.1


def import_motion_models(config: CameraMotionConfig) -> None:
    """Import what the configured camera motion needs (scipy.signal for ``tracking``) now.

    scipy.signal costs about a second, so it is not imported with this module; a run imports
    it before it starts rather than in its first candidates (an interrupt that lands during a
    first import of scipy could end the process with SIGINT instead of a clean exit).
    """
    if config.mode == 'tracking' or (config.mode == 'mixed' and config.mixture[2] > 0):
        import scipy.signal  # noqa: F401


def first_order_lag(target: np.ndarray, alpha: float, initial: float) -> np.ndarray:
    """Discrete first-order low-pass of ``target [T]`` whose state before frame 0 is ``initial``;
    frame 0 keeps ``initial`` (the camera has not reacted yet)."""
    if len(target) == 0:
        return target.copy()
    out = np.empty_like(target)
    out[0] = initial
    if len(target) > 1:
        zi = np.array([(1.0 - alpha) * initial])
        # Imported here: scipy.signal costs about a second of start-up, and only the tracking
        # camera needs it.
        from scipy.signal import lfilter

        out[1:], _ = lfilter([alpha], [1.0, -(1.0 - alpha)], target[:-1], zi=zi)
    return out


def operator_pan_tilt(want_heading: np.ndarray, want_tilt: np.ndarray, heading0: float,
                       tilt0: float, dt: float, m: CameraMotion) -> tuple[np.ndarray, np.ndarray]:
    """Heading and tilt ``[T]`` of a camera an operator re-centres on the target (``ptz``).

    A two-state machine per frame: *holding* until the angular offset between the optical axis
    and the target (``want_*``) exceeds the dead zone, then *slewing* towards the target at
    ``rate_rad_s`` until the offset is below ``recentre_rad``; the command is capped so that it
    would not pass the target within one frame. The actual angular rate follows the command
    through a first-order lag of ``rate_lag_s``, so moves start and stop smoothly (and may end
    slightly past the re-centre offset). Frame 0 keeps the base pose. A plain loop over frames:
    the state machine is sequential, and tracks are at most a few thousand frames.
    """
    count = len(want_heading)
    heading = np.empty(count)
    tilt = np.empty(count)
    beta = 1.0 - math.exp(-dt / m.rate_lag_s)
    h, v, rate_h, rate_v, slewing = heading0, tilt0, 0.0, 0.0, False
    for k in range(count):
        heading[k], tilt[k] = h, v
        err_h = float(want_heading[k]) - h
        err_v = float(want_tilt[k]) - v
        offset = math.hypot(err_h * math.cos(v), err_v)
        # Hysteresis: a move starts outside the dead zone and ends once re-centred.
        slewing = offset > (m.recentre_rad if slewing else m.deadzone_rad)
        cmd_h = cmd_v = 0.0
        if slewing and offset > 0:
            # Slew rate along the offset, capped so one frame never passes the target.
            speed = min(m.rate_rad_s, offset / dt) / offset
            cmd_h, cmd_v = speed * err_h, speed * err_v
        rate_h += beta * (cmd_h - rate_h)
        rate_v += beta * (cmd_v - rate_v)
        h += rate_h * dt
        v += rate_v * dt
    return heading, tilt


_STATIC = CameraMotion()


def _lerp(u: float, bounds: tuple[float, float]) -> float:
    return bounds[0] + u * (bounds[1] - bounds[0])


def camera_motion_from_draws(config: CameraMotionConfig, m: list[float] | None) -> CameraMotion:
    """The sampled camera motion of a scene (the static one when there are no draws)."""
    if m is None:
        return _STATIC
    mode = config.mode
    if mode == 'mixed':
        # The eighth draw picks the mode, so the other draws mean the same in every mode.
        cumulative = np.cumsum(config.mixture) / sum(config.mixture)
        index = int(np.searchsorted(cumulative, m[7], side='right'))
        mode = MIXED_MODES[min(index, len(MIXED_MODES) - 1)]
        if mode == 'static':
            return _STATIC
    deadzone = float(np.radians(_lerp(m[0], config.ptz_deadzone_deg)))
    return CameraMotion(
        mode=mode,
        pan_amplitude_rad=float(np.radians(_lerp(m[0], config.pan_amplitude_deg))),
        tilt_amplitude_rad=float(np.radians(_lerp(m[1], config.tilt_amplitude_deg))),
        pan_period_s=_lerp(m[2], config.period_s), tilt_period_s=_lerp(m[3], config.period_s),
        pan_phase_rad=-np.pi + 2 * np.pi * m[4], tilt_phase_rad=-np.pi + 2 * np.pi * m[5],
        lag_s=_lerp(m[6], config.tracking_lag_s),
        # ptz reuses the draws the sinusoid and tracking parameters come from (independent
        # uniforms), so adding the mode did not change the random stream of the others.
        deadzone_rad=deadzone, recentre_rad=deadzone * _lerp(m[2], config.ptz_recentre_fraction),
        rate_rad_s=float(np.radians(_lerp(m[1], config.ptz_rate_deg_s))),
        rate_lag_s=_lerp(m[6], config.ptz_rate_lag_s))
