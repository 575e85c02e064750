"""Input augmentation for synthetic training windows: label noise and label artefacts.

Synthetic tracks are perfect; real annotations (box centres) are not. Seeded with an explicit
``numpy.random.Generator`` and vectorised over windows, :class:`AugmentConfig` selects: the
paper's white Gaussian noise; the label-artefact recipe (log-uniform per-window noise, key-frame
interpolation, spikes and steps, optionally temporally correlated); physical perturbations
(``acceleration_noise_px``, ``velocity_noise_px``); and label styles in a share of the windows
(the kernels of :mod:`uav_common.label_styles`); and missed detections (:func:`augment_misses`,
drawn after everything else). Everything applies to the observed inputs only, except with
``noise_on_targets`` / ``artefacts_on_targets`` and the physical perturbations, which move the
whole window; misses only ever hide observed frames. The defaults are the shipped recipe
(config/defaults/train.yaml); the paper's is config/paper/train.yaml. Each recipe, its order
within a window and why it is there: docs/TRAINING.md, "The augmentation in full".
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from uav_common.configuration import require
from uav_common.label_styles import (
    ROUNDINGS,
    STYLES,
    hold_labels,
    round_labels,
    scale_motion,
    slow_factor,
)
from uav_common.noise import ar1_filter
from uav_predict.data.misses import window_misses

#: Label styles a window can be given instead of the noise recipe (``label_style_weights``):
#: all but ``keyframed`` and ``detected``, which the recipe's interpolation and label noise are.
LABEL_STYLES = tuple(name for name in STYLES if name not in ('keyframed', 'detected'))


@dataclass(frozen=True)
class AugmentConfig:
    """Augmentation of observed windows (defaults: the shipped recipe, see the module
    docstring).

    Attributes:
        enabled: Master switch (off = windows unchanged).
        noise_sigma_px: ``(low, high)`` of the per-window white-noise sigma, drawn log-uniform;
            equal bounds give a fixed sigma (the paper: 1.5 px); ``(0, 0)`` disables noise.
        noise_correlation_frames: ``(low, high)`` of the label noise's correlation time,
            frames, uniform per window: the noise becomes a stationary AR(1) process with
            ``phi = exp(-1 / tau)`` and the same sigma, as when a box drifts off the target
            for a few frames and back; ``(0, 0)`` keeps it white.
        noise_on_targets: Also add the window's label noise to its future points.
        artefacts_on_targets: Apply noise, interpolation and jumps to the whole window
            (observed + future), as real labels carry them in both parts.
        acceleration_noise_px: ``(low, high)`` per-window sigma of a white image acceleration,
            pixels per frame squared, log-uniform, applied to observed and future points;
            ``(0, 0)`` disables it.
        acceleration_noise_future_only: Apply the acceleration noise to the future points
            only, starting at the last observed frame with zero offset and velocity: the
            observed track stays as planned and only the predicted spread learns it (a
            calibration device; off by default).
        velocity_noise_px: ``(low, high)`` per-window stationary sigma of a mean-reverting
            (Ornstein-Uhlenbeck) image velocity, pixels per frame, log-uniform, applied to
            observed and future points; ``(0, 0)`` disables it.
        velocity_noise_tau_frames: ``(low, high)`` of its correlation time, frames, uniform.
        interpolation_fraction: Fraction of windows replaced by linear interpolation between
            key frames.
        keyframe_interval: ``(low, high)`` frames between key frames (inclusive, uniform).
        jump_fraction: Fraction of windows given a spike or a persistent step.
        jump_px: ``(low, high)`` jump magnitude, pixels (random direction).
        jump_distribution: How the magnitude is drawn between the bounds: ``uniform`` or
            ``log_uniform`` (heavy-tailed, as real label jumps: many small re-drawn boxes, a
            few large jumps to another object).
        spike_probability: Probability that a jump is a one-frame spike rather than a step.
        label_style_fraction: Fraction of windows given a label style (module docstring)
            instead of noise, interpolation and jumps; 0 = none.
        label_style_weights: Relative weights of :data:`LABEL_STYLES`.
        rounding: How ``rounded`` windows are rounded
            (:func:`uav_common.label_styles.round_labels`): ``centre_half_px`` (centres on the
            half-pixel grid, the shipped models' training) or ``corners`` (whole-pixel boxes
            of an integer square size per window, drawn in ``rounded_box_px``).
        rounded_box_px: ``(low, high)`` integer box size of a ``corners`` window, px, uniform
            (inclusive); drawn after every other draw, and only for ``corners``.
        hold_probability: ``(low, high)`` per-window probability that a ``held`` label
            repeats the previous one, uniform.
        hold_max_run_frames: Longest run of identical ``held`` labels, frames (1 = never
            held); None (YAML null) = no cap, the shipped models' training.
        duplicate_every_frames: ``(low, high)`` frames between duplicates of
            ``fps_converted`` (inclusive, uniform; 6 = 25 -> 30 fps).
        slow_median_step_px: ``(low, high)`` median step of a ``slow`` window, px,
            log-uniform.
        miss_fraction: Fraction of windows given missed detections (:func:`augment_misses`;
            0 = none; 0.5 the shipped recipe).
        miss_rate: ``(low, high)`` per-window miss rate, uniform; ``high`` at most
            ``low_burst / (1 + low_burst)`` for the lower bound of ``miss_burst_frames``.
        miss_burst_frames: ``(low, high)`` per-window mean length of a run of misses,
            frames, uniform, ``low >= 1`` (two-state Gilbert-Elliott chain).
    """

    enabled: bool = True
    noise_sigma_px: tuple[float, float] = (0.2, 3.0)
    noise_correlation_frames: tuple[float, float] = (0.5, 4.0)
    noise_on_targets: bool = False
    artefacts_on_targets: bool = True
    acceleration_noise_px: tuple[float, float] = (0.0, 0.0)
    acceleration_noise_future_only: bool = False
    velocity_noise_px: tuple[float, float] = (0.0, 0.0)
    velocity_noise_tau_frames: tuple[float, float] = (2.0, 10.0)
    interpolation_fraction: float = 0.3
    keyframe_interval: tuple[int, int] = (3, 10)
    jump_fraction: float = 0.3
    jump_px: tuple[float, float] = (5.0, 250.0)
    jump_distribution: str = 'log_uniform'
    spike_probability: float = 0.5
    label_style_fraction: float = 0.0
    label_style_weights: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0)
    rounding: str = 'centre_half_px'
    rounded_box_px: tuple[int, int] = (2, 40)
    hold_probability: tuple[float, float] = (0.15, 0.6)
    hold_max_run_frames: int | None = None
    duplicate_every_frames: tuple[int, int] = (4, 8)
    slow_median_step_px: tuple[float, float] = (0.1, 2.0)
    miss_fraction: float = 0.5
    miss_rate: tuple[float, float] = (0.0, 0.4)
    miss_burst_frames: tuple[float, float] = (1.0, 10.0)

    def __post_init__(self) -> None:
        self._check_switches()
        self._check_noise()
        self._check_jumps()
        self._check_label_styles()
        self._check_misses()

    def _check_misses(self) -> None:
        """The missed-detection settings."""
        require(isinstance(self.miss_fraction, int | float)
                and not isinstance(self.miss_fraction, bool)
                and 0.0 <= self.miss_fraction <= 1.0, 'miss_fraction', self.miss_fraction,
                'a fraction in [0, 1]')
        for name in ('miss_rate', 'miss_burst_frames'):
            pair = getattr(self, name)
            require(isinstance(pair, tuple) and len(pair) == 2
                    and all(isinstance(v, int | float) and not isinstance(v, bool)
                            and np.isfinite(v) for v in pair) and pair[0] <= pair[1],
                    name, pair, 'a pair (low, high) of numbers, low <= high')
        low_b = self.miss_burst_frames[0]
        require(low_b >= 1.0, 'miss_burst_frames', self.miss_burst_frames,
                'a pair 1 <= low <= high (mean frames per run of misses)')
        most = low_b / (1.0 + low_b)
        require(self.miss_rate[0] >= 0.0 and self.miss_rate[1] <= most, 'miss_rate',
                self.miss_rate, f'a pair 0 <= low <= high <= {most:g} (bursts of mean '
                f'{low_b:g} frames must fit between detections)')

    def _check_switches(self) -> None:
        """The true/false settings."""
        require(isinstance(self.enabled, bool), 'enabled', self.enabled, 'true or false')
        require(isinstance(self.noise_on_targets, bool), 'noise_on_targets',
                self.noise_on_targets, 'true or false')
        require(isinstance(self.artefacts_on_targets, bool), 'artefacts_on_targets',
                self.artefacts_on_targets, 'true or false')
        require(isinstance(self.acceleration_noise_future_only, bool),
                'acceleration_noise_future_only', self.acceleration_noise_future_only,
                'true or false')

    def _check_noise(self) -> None:
        """The pairs (low, high) and the noise ranges."""
        for name in ('noise_sigma_px', 'keyframe_interval', 'jump_px', 'acceleration_noise_px',
                     'velocity_noise_px', 'velocity_noise_tau_frames', 'noise_correlation_frames'):
            pair = getattr(self, name)
            require(isinstance(pair, tuple) and len(pair) == 2
                    and all(np.isfinite(v) for v in pair), name, pair, 'a pair (low, high)')
        low, high = self.noise_sigma_px
        require((low == high == 0) or (0 < low <= high), 'noise_sigma_px', self.noise_sigma_px,
                '(0, 0) or 0 < low <= high (log-uniform needs positive bounds)')
        low_a, high_a = self.acceleration_noise_px
        require((low_a == high_a == 0) or (0 < low_a <= high_a), 'acceleration_noise_px',
                self.acceleration_noise_px, '(0, 0) or 0 < low <= high')
        low_v, high_v = self.velocity_noise_px
        require((low_v == high_v == 0) or (0 < low_v <= high_v), 'velocity_noise_px',
                self.velocity_noise_px, '(0, 0) or 0 < low <= high')
        low_c, high_c = self.noise_correlation_frames
        require((low_c == high_c == 0) or (0 < low_c <= high_c), 'noise_correlation_frames',
                self.noise_correlation_frames, '(0, 0) or 0 < low <= high (frames)')
        low_tau, high_tau = self.velocity_noise_tau_frames
        require(0 < low_tau <= high_tau, 'velocity_noise_tau_frames',
                self.velocity_noise_tau_frames, '0 < low <= high (frames)')

    def _check_jumps(self) -> None:
        """Keyframes, jumps and the fractions."""
        low_k, high_k = self.keyframe_interval
        require(all(isinstance(v, int) for v in self.keyframe_interval) and 2 <= low_k <= high_k,
                'keyframe_interval', self.keyframe_interval, 'integers 2 <= low <= high')
        require(0 <= self.jump_px[0] <= self.jump_px[1], 'jump_px', self.jump_px,
                '0 <= low <= high')
        require(self.jump_distribution in ('uniform', 'log_uniform'), 'jump_distribution',
                self.jump_distribution, "'uniform' or 'log_uniform'")
        require(self.jump_distribution == 'uniform' or self.jump_px[0] > 0, 'jump_px',
                self.jump_px, 'a positive low bound for log_uniform')
        for name in ('interpolation_fraction', 'jump_fraction', 'spike_probability',
                     'label_style_fraction'):
            value = getattr(self, name)
            require(0.0 <= value <= 1.0, name, value, 'a fraction in [0, 1]')

    def _check_label_styles(self) -> None:
        """The label-style mix and each style's settings."""
        weights = self.label_style_weights
        require(isinstance(weights, tuple) and len(weights) == len(LABEL_STYLES)
                and all(isinstance(w, int | float) and not isinstance(w, bool)
                        and np.isfinite(w) and w >= 0 for w in weights) and sum(weights) > 0,
                'label_style_weights', weights,
                f'{len(LABEL_STYLES)} weights >= 0 ({", ".join(LABEL_STYLES)}), not all 0')
        require(self.rounding in ROUNDINGS, 'rounding', self.rounding,
                f'one of {", ".join(ROUNDINGS)}')
        low_b, high_b = self.rounded_box_px
        require(all(isinstance(v, int) and not isinstance(v, bool) for v in self.rounded_box_px)
                and 1 <= low_b <= high_b, 'rounded_box_px', self.rounded_box_px,
                'integers 1 <= low <= high (px)')
        run = self.hold_max_run_frames
        require(run is None or (isinstance(run, int) and not isinstance(run, bool) and run >= 1),
                'hold_max_run_frames', run, 'null (no cap) or an integer >= 1 (frames)')
        low_h, high_h = self.hold_probability
        require(isinstance(self.hold_probability, tuple) and 0 <= low_h <= high_h < 1,
                'hold_probability', self.hold_probability, 'a pair 0 <= low <= high < 1')
        low_d, high_d = self.duplicate_every_frames
        require(all(isinstance(v, int) and not isinstance(v, bool)
                    for v in self.duplicate_every_frames) and 2 <= low_d <= high_d,
                'duplicate_every_frames', self.duplicate_every_frames,
                'integers 2 <= low <= high')
        low_s, high_s = self.slow_median_step_px
        require(isinstance(self.slow_median_step_px, tuple) and 0 < low_s <= high_s
                and np.isfinite(high_s), 'slow_median_step_px', self.slow_median_step_px,
                'a pair 0 < low <= high, px')


def _noise_sigma(rng: np.random.Generator, count: int, config: AugmentConfig) -> np.ndarray:
    """``[W]`` per-window sigma, pixels, log-uniform between the bounds."""
    low, high = config.noise_sigma_px
    if high == 0:
        return np.zeros(count)
    return np.exp(rng.uniform(np.log(low), np.log(high), size=count))


def ou_displacement(rng: np.random.Generator, shape: tuple[int, ...],
                    sigma_px: tuple[float, float],
                    tau_frames: tuple[float, float]) -> np.ndarray:
    """``[W, L, 2]`` displacement of an integrated Ornstein-Uhlenbeck image velocity.

    Per window: ``sigma`` log-uniform in ``sigma_px`` (px/frame), ``tau`` uniform in
    ``tau_frames``; the velocity starts in its stationary distribution, ``v[t+1] = phi v[t] +
    sqrt(1 - phi^2) sigma e[t]`` with ``phi = exp(-1 / tau)``, and the displacement is its
    cumulative sum.
    """
    W, L, _ = shape
    sigma = np.exp(rng.uniform(np.log(sigma_px[0]), np.log(sigma_px[1]), W))  # [W] px/frame
    phi = np.exp(-1.0 / rng.uniform(tau_frames[0], tau_frames[1], W))  # [W]
    shocks = rng.standard_normal((W, L, 2))
    velocity = np.empty((W, L, 2))
    velocity[:, 0] = sigma[:, None] * shocks[:, 0]
    innovation = (np.sqrt(1.0 - phi ** 2) * sigma)[:, None]  # [W, 1]
    for t in range(1, L):
        velocity[:, t] = phi[:, None] * velocity[:, t - 1] + innovation * shocks[:, t]
    return np.cumsum(velocity, axis=1)


def interpolate_keyframes(observed_px: np.ndarray, keyframe: np.ndarray) -> np.ndarray:
    """Replace every non-key frame by linear interpolation between its neighbouring key frames.

    Args:
        observed_px: ``[W, T, 2]`` pixels.
        keyframe: ``[W, T]`` bool; the first and last frame of each window must be key frames
            (so every frame has a key frame on both sides).

    Returns:
        ``[W, T, 2]``; key frames unchanged.
    """
    W, T, _ = observed_px.shape
    t = np.arange(T)
    previous = np.maximum.accumulate(np.where(keyframe, t, 0), axis=1)  # [W, T]
    following = np.minimum.accumulate(np.where(keyframe, t, T - 1)[:, ::-1], axis=1)[:, ::-1]
    span = np.maximum(following - previous, 1)
    fraction = ((t - previous) / span)[..., None]  # [W, T, 1]
    rows = np.arange(W)[:, None]
    start = observed_px[rows, previous]  # [W, T, 2]
    end = observed_px[rows, following]
    return start + fraction * (end - start)


def augment_windows(observed_px: np.ndarray, future_px: np.ndarray, rng: np.random.Generator,
                    config: AugmentConfig) -> tuple[np.ndarray, np.ndarray]:
    """Augmented copies of training windows.

    Args:
        observed_px: ``[W, T, 2]`` observed positions, pixels.
        future_px: ``[W, N, 2]`` future positions, pixels (changed only by
            ``noise_on_targets``).
        rng: The random stream; the same state gives the same result.
        config: What to apply.

    Returns:
        ``(observed_px [W, T, 2], future_px [W, N, 2])``, new arrays.
    """
    observed = np.array(observed_px, dtype=float, copy=True)
    future = np.array(future_px, dtype=float, copy=True)
    if not config.enabled or observed.shape[0] == 0:
        return observed, future
    T_observed = observed.shape[1]
    observed, future, config = _perturb_motion(observed, future, rng, config)
    if config.artefacts_on_targets:
        whole = np.concatenate([observed, future], axis=1)  # [W, T + N, 2]
        plain = dataclasses.replace(config, artefacts_on_targets=False, noise_on_targets=False)
        whole, _ = augment_windows(whole, future[:, :0], rng, plain)
        return whole[:, :T_observed], whole[:, T_observed:]
    return _label_artefacts(observed, future, rng, config)


def _perturb_motion(observed: np.ndarray, future: np.ndarray, rng: np.random.Generator,
                    config: AugmentConfig
                    ) -> tuple[np.ndarray, np.ndarray, AugmentConfig]:
    """The acceleration and velocity noise of the whole windows (``[W, T, 2]``,
    ``[W, N, 2]`` px), and ``config`` without them (they are applied once)."""
    T_observed = observed.shape[1]
    if config.acceleration_noise_px[1] > 0:
        whole = np.concatenate([observed, future], axis=1)  # [W, T + N, 2]
        low, high = config.acceleration_noise_px
        sigma_a = np.exp(rng.uniform(np.log(low), np.log(high), size=whole.shape[0]))
        acceleration = sigma_a[:, None, None] * rng.standard_normal(whole.shape)
        if config.acceleration_noise_future_only:
            acceleration[:, :T_observed] = 0.0  # the drift starts after the last observation
        whole += np.cumsum(np.cumsum(acceleration, axis=1), axis=1)
        observed, future = whole[:, :T_observed], whole[:, T_observed:]
        config = dataclasses.replace(config, acceleration_noise_px=(0.0, 0.0))
    if config.velocity_noise_px[1] > 0:
        whole = np.concatenate([observed, future], axis=1)  # [W, T + N, 2]
        whole += ou_displacement(rng, whole.shape, config.velocity_noise_px,
                                 config.velocity_noise_tau_frames)
        observed, future = whole[:, :T_observed], whole[:, T_observed:]
        config = dataclasses.replace(config, velocity_noise_px=(0.0, 0.0))
    return observed, future, config


@dataclass(frozen=True)
class _ArtefactDraws:
    """The random quantities of the label recipe, one per window (``[W]``, noise
    ``[W, T, 2]`` and ``[W, N, 2]``), all drawn whether used or not."""

    sigma: np.ndarray  # px
    noise_observed: np.ndarray
    noise_future: np.ndarray
    interpolate: np.ndarray
    interval: np.ndarray
    phase: np.ndarray
    jump: np.ndarray
    magnitude: np.ndarray  # px
    angle: np.ndarray
    onset: np.ndarray
    spike: np.ndarray


def _draw_artefacts(rng: np.random.Generator, W: int, T: int, future_shape: tuple[int, ...],
                    config: AugmentConfig) -> _ArtefactDraws:
    """Every random quantity of the label recipe for every window, whether used or not, so
    that one option's setting does not shift the random stream of the others."""
    sigma = _noise_sigma(rng, W, config)  # [W] px
    # float32 draws: half the memory for the million-window datasets of a real run.
    noise_observed = rng.standard_normal((W, T, 2), dtype=np.float32)
    noise_future = rng.standard_normal(future_shape, dtype=np.float32)
    interpolate = rng.random(W) < config.interpolation_fraction
    interval = rng.integers(config.keyframe_interval[0], config.keyframe_interval[1] + 1, W)
    phase = rng.integers(0, np.iinfo(np.int64).max, W) % interval
    jump = rng.random(W) < config.jump_fraction
    if config.jump_distribution == 'log_uniform':
        magnitude = np.exp(rng.uniform(np.log(config.jump_px[0]), np.log(config.jump_px[1]), W))
    else:
        magnitude = rng.uniform(config.jump_px[0], config.jump_px[1], W)
    angle = rng.uniform(0.0, 2.0 * np.pi, W)
    onset = rng.integers(1, T, W)  # the first frame that jumps (never the first one)
    spike = rng.random(W) < config.spike_probability
    if config.noise_correlation_frames[1] > 0:  # drawn last: the other draws stay the same
        tau = rng.uniform(*config.noise_correlation_frames, W)
        both = ar1_filter(np.concatenate([noise_observed, noise_future], axis=1),
                          np.exp(-1.0 / tau))
        noise_observed, noise_future = both[:, :T], both[:, T:]
    return _ArtefactDraws(sigma, noise_observed, noise_future, interpolate, interval, phase,
                          jump, magnitude, angle, onset, spike)


def _label_artefacts(observed: np.ndarray, future: np.ndarray, rng: np.random.Generator,
                     config: AugmentConfig) -> tuple[np.ndarray, np.ndarray]:
    """Label noise, interpolation, jumps and label styles on the observed windows
    ``[W, T, 2]`` px (in place; the future ``[W, N, 2]`` only by ``noise_on_targets`` and
    ``slow`` styles)."""
    W: int  # the draws' size: typed, else the stubs pick their scalar (size=None) overloads
    T: int
    W, T, _ = observed.shape
    clean = observed.copy() if config.label_style_fraction > 0 else observed
    draws = _draw_artefacts(rng, W, T, future.shape, config)
    observed += draws.sigma[:, None, None] * draws.noise_observed
    if config.noise_on_targets:
        future += draws.sigma[:, None, None] * draws.noise_future

    t = np.arange(T)
    if draws.interpolate.any():
        keyframe = (t[None, :] - draws.phase[:, None]) % draws.interval[:, None] == 0  # [W, T]
        keyframe[:, 0] = keyframe[:, -1] = True
        selected = np.flatnonzero(draws.interpolate)
        observed[selected] = interpolate_keyframes(observed[selected], keyframe[selected])

    if draws.jump.any():
        offset = draws.magnitude[:, None] * np.stack([np.cos(draws.angle),
                                                      np.sin(draws.angle)], axis=1)  # [W, 2]
        affected = np.where(draws.spike[:, None], t[None, :] == draws.onset[:, None],
                            t[None, :] >= draws.onset[:, None])  # [W, T]
        affected &= draws.jump[:, None]
        observed += affected[..., None] * offset[:, None, :]
    if config.label_style_fraction > 0:  # drawn after everything else
        styled, labels, factor = label_styled_windows(clean, rng, config)
        observed[styled] = labels
        # a slowed window's future slows with it (about the same first point); the other
        # styles leave targets alone unless they are part of the window (artefacts_on_targets)
        slowed = styled[factor < 1.0]
        future[slowed] = scale_motion(future[slowed], factor[factor < 1.0], clean[slowed, :1])
    return observed, future


def label_styled_windows(clean_px: np.ndarray, rng: np.random.Generator,
                         config: AugmentConfig
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which windows get a label style, their labels, and the motion scale of each:
    ``(index [S], labels [S, T, 2], factor [S])`` (``factor`` < 1 for ``slow`` windows, whose
    future, when not part of ``clean_px``, must be scaled the same way about the first point).

    Args:
        clean_px: ``[W, T, 2]`` windows before any label noise.
        rng: The random stream (every draw is made for every window).
        config: ``label_style_fraction`` and the styles' parameters.
    """
    W: int
    T: int
    W, T, _ = clean_px.shape
    chosen = rng.random(W) < config.label_style_fraction
    weights = np.asarray(config.label_style_weights, dtype=float)
    style = rng.choice(len(LABEL_STYLES), size=W, p=weights / weights.sum())
    hold_p = rng.uniform(*config.hold_probability, W)
    hold_draw = rng.random((W, T))
    every = rng.integers(config.duplicate_every_frames[0],
                         config.duplicate_every_frames[1] + 1, W)
    phase = rng.integers(0, np.iinfo(np.int64).max, W) % every
    low, high = config.slow_median_step_px
    slow_step = np.exp(rng.uniform(np.log(low), np.log(high), W))
    index = np.flatnonzero(chosen)
    labels = np.array(clean_px[index], dtype=float, copy=True)
    kind = np.asarray(LABEL_STYLES)[style[index]]
    t = np.arange(T)[None, :]
    rounded = kind == 'rounded'
    box = None
    if config.rounding == 'corners':  # drawn last: the default's stream stays the same
        size = rng.integers(config.rounded_box_px[0], config.rounded_box_px[1] + 1, W)
        box = np.broadcast_to(size[index][rounded, None, None], labels[rounded].shape)
    labels[rounded] = round_labels(labels[rounded], box, rounding=config.rounding)[0]
    held = kind == 'held'
    labels[held] = hold_labels(labels[held], hold_draw[index][held] < hold_p[index][held, None],
                               max_run=config.hold_max_run_frames)
    converted = kind == 'fps_converted'
    duplicate = (t - phase[index][converted, None]) % every[index][converted, None] == 0
    labels[converted] = hold_labels(labels[converted], duplicate)
    slow = kind == 'slow'
    factor = np.ones(index.size)
    if slow.any():
        factor[slow] = slow_factor(labels[slow], slow_step[index][slow])
        labels[slow] = scale_motion(labels[slow], factor[slow])
    return index, labels, factor


def augment_misses(rng: np.random.Generator, count: int, frames: int,
                   config: AugmentConfig) -> np.ndarray | None:
    """``[W, T]`` True where a frame of ``count`` windows of ``frames`` observed frames stays
    detected (:func:`uav_predict.data.misses.window_misses`), or None when the config hides
    nothing (then nothing is drawn). Draw it after :func:`augment_windows`, from the same
    stream: the other draws stay those of a config without misses."""
    if not config.enabled or config.miss_fraction <= 0.0 or count == 0:
        return None
    return window_misses(rng, count, frames, config.miss_fraction, config.miss_rate,
                         config.miss_burst_frames)
