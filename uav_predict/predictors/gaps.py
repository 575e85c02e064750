"""Windows with missed detections: how every predictor reads a history with holes.

A window ``[B, L, 2]`` px has one row per camera frame, oldest first; a row of NaN is a frame
in which the target was not detected, and the last row is the current frame (NaN while the
track coasts). Every built-in predictor (``reads_gaps = True``) accepts such windows as long as
each track has a detection in it. The classical predictors use the detections they have, at
their frame times (:func:`present_groups`); the learned model, which was trained on complete
windows, reads a window with holes through :func:`bridged_forecast`: holes are filled by linear
interpolation, and a track that coasts is forecast from its last detection on. The design and
its calibration are in docs/MISSED_DETECTIONS.md.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np

from uav_predict.errors import UavPredictError
from uav_predict.predictors.base import ImageFrames, Prediction

#: ``forward(windows [B, T, 2] px, tracks [B]) -> Prediction``: complete windows' forecasts
#: (``tracks`` index the caller's batch, for per-track image frames).
Forward = Callable[[np.ndarray, np.ndarray], Prediction]
#: ``complete(windows [B, T, 2] px, frames) -> Prediction``: a learned model's own predict.
Complete = Callable[[np.ndarray, ImageFrames | None], Prediction]


def checked_shape(observed_px: np.ndarray, T: int, name: str) -> np.ndarray:
    """``observed_px`` as a ``[B, L, 2]`` array with ``L >= T`` (a learned model's input).

    Raises:
        UavPredictError: On another shape, or fewer than ``T`` frames.
    """
    observed = np.asarray(observed_px)
    if observed.ndim != 3 or observed.shape[2] != 2:
        msg = f'observed_px must have shape [B, T, 2], got {observed.shape}'
        raise UavPredictError(msg)
    if observed.shape[1] < T:
        msg = f'{name} needs at least {T} observed points, got {observed.shape[1]}'
        raise UavPredictError(msg)
    return observed


def predict_with_gaps(observed_px: np.ndarray, T: int, name: str, complete: Complete,
                      frames: ImageFrames | None) -> Prediction:
    """A learned model's ``predict``: ``complete`` itself when the last ``T`` frames are all
    detected, else :func:`bridged_forecast` around it.

    Raises:
        UavPredictError: On a wrong shape or fewer than ``T`` frames, an infinite value, a
            half-NaN point or a track with no detection.
    """
    observed = checked_shape(observed_px, T, name)
    if np.isfinite(observed[:, -T:]).all():
        return complete(observed_px, frames)

    def forward(window: np.ndarray, tracks: np.ndarray) -> Prediction:
        return complete(window, frames.select(tracks) if frames is not None else None)

    return bridged_forecast(observed, T, forward)


def reads_gaps(predictor: object) -> bool:
    """True if ``predictor`` accepts windows with missed frames (NaN rows)."""
    return bool(getattr(predictor, 'reads_gaps', False))


def present_rows(observed_px: np.ndarray, name: str) -> np.ndarray:
    """``[B, L]`` True where a frame has a detection; raises if a track has none, or if a
    value is infinite or a row half NaN (not a missed frame: a malformed one)."""
    nan = np.isnan(observed_px)
    bad = np.isinf(observed_px).any(axis=2) | (nan[..., 0] != nan[..., 1])
    if bad.any():
        tracks = np.flatnonzero(bad.any(axis=1))
        msg = (f'{name}: observed_px has non-finite values in track(s) {tracks[:10].tolist()} '
               '(inf, or NaN in one coordinate; a missed frame is a NaN row)')
        raise UavPredictError(msg)
    present = ~nan[..., 0]
    empty = ~present.any(axis=1)
    if empty.any():
        msg = (f'{name}: track(s) {np.flatnonzero(empty)[:10].tolist()} have no detection '
               'in the window')
        raise UavPredictError(msg)
    return present


def present_groups(present: np.ndarray) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Per distinct pattern of detections in ``present [B, L]``: ``(tracks, frames)``, the
    tracks with that pattern and the indices of their detected frames (oldest first)."""
    packed = np.packbits(present, axis=1)
    _, inverse = np.unique(packed, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    for g in range(int(inverse.max()) + 1):
        tracks = np.flatnonzero(inverse == g)
        yield tracks, np.flatnonzero(present[tracks[0]])


def trailing_misses(present: np.ndarray) -> np.ndarray:
    """``[B]`` frames since each track's last detection (0: the current frame has one)."""
    L = present.shape[1]
    last = L - 1 - np.argmax(present[:, ::-1], axis=1)
    return (L - 1 - last).astype(np.int64)


def fill_holes(window: np.ndarray, present: np.ndarray) -> np.ndarray:
    """``window [B, T, 2]`` with its missed frames filled: linear interpolation between
    detections, and constant velocity from the two nearest detections outside them (constant
    position with one detection). Detected rows are returned unchanged."""
    B, T, _ = window.shape
    t = np.arange(T)
    prev = np.maximum.accumulate(np.where(present, t, -1), axis=1)  # [B, T] last at or before
    nxt = np.minimum.accumulate(np.where(present, t, T)[:, ::-1], axis=1)[:, ::-1]
    first, last = nxt[:, 0], prev[:, -1]  # [B] the first and last detected frame
    # the detection after the first and before the last (themselves when there is one)
    track = np.arange(B)
    second = np.where(first + 1 < T, nxt[track, np.minimum(first + 1, T - 1)], T)
    second = np.where(second < T, second, first)
    before_last = np.where(last >= 1, prev[track, np.maximum(last - 1, 0)], -1)
    before_last = np.where(before_last >= 0, before_last, last)
    rows = track[:, None]
    # interpolation anchors per frame: interior holes between prev and nxt, leading ones from
    # (first, second), trailing ones from (before_last, last)
    lo = np.where(prev < 0, first[:, None], np.where(nxt >= T, before_last[:, None], prev))
    hi = np.where(prev < 0, second[:, None], np.where(nxt >= T, last[:, None], nxt))
    p_lo, p_hi = window[rows, lo], window[rows, hi]  # [B, T, 2]
    span = (hi - lo).astype(float)
    frac = np.divide(t - lo, span, out=np.zeros_like(span), where=span > 0)
    filled = p_lo + frac[..., None] * (p_hi - p_lo)
    return np.where(present[..., None], window, filled)


def _shifted_window(observed: np.ndarray, present: np.ndarray, end: np.ndarray, T: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The ``T`` frames of each track ending at frame ``end [B]`` (earlier than the given
    context: missed), as ``(window [B, T, 2], present [B, T])``."""
    index = end[:, None] + np.arange(-T + 1, 1)  # [B, T]
    inside = index >= 0
    index = np.maximum(index, 0)
    rows = np.arange(observed.shape[0])[:, None]
    return observed[rows, index], present[rows, index] & inside


def bridged_forecast(observed: np.ndarray, T: int, forward: Forward) -> Prediction:
    """A learned model's forecast from a window that may have missed frames.

    ``forward`` forecasts complete ``T``-frame windows. A track detected in the current frame
    is forecast from its last ``T`` frames with the holes filled (:func:`fill_holes`). A track
    that has coasted ``c`` frames is forecast from its last detection (the ``T`` frames ending
    there, filled): its step ``j`` is that forecast's step ``c + j`` while ``c + j`` is within
    the horizon ``N``; beyond it each component goes on at its last step's velocity, its
    covariance growing as it grew into the last step (:func:`_beyond_horizon`). One model call
    for every track, coasting or not.

    Args:
        observed: ``[B, L, 2]`` px, ``L >= T``, NaN rows for missed frames (see the module
            docstring); ``L - T`` frames before the ones used are context for a coasting
            track's window.
        T: Frames the model reads.
        forward: ``forward(windows [B', T, 2], tracks [B'])`` for the tracks given (an
            index array, for the per-track image frames).
    """
    present = present_rows(observed, 'gap bridging')
    B, L, _ = observed.shape
    coast = trailing_misses(present)
    window, seen = _shifted_window(observed, present, L - 1 - coast, T)
    made = forward(fill_holes(window, seen), np.arange(B))
    coasting = np.flatnonzero(coast > 0)
    if coasting.size == 0:
        return made
    moved = _beyond_horizon(made.select(coasting), coast[coasting])
    mean, cov, weight = made.mean_px.copy(), made.cov_px2.copy(), made.weight.copy()
    mean[coasting], cov[coasting], weight[coasting] = moved.mean_px, moved.cov_px2, moved.weight
    return Prediction(mean, cov, weight)


def _beyond_horizon(made: Prediction, coast: np.ndarray) -> Prediction:
    """``made`` (forecasts from the last detection) moved on by ``coast [C]`` frames: step
    ``j`` is step ``c + j``; past the horizon each component's mean goes on at the velocity of
    its last step, and its covariance is the last step's times ``((N + k) / N) ** p``, ``p``
    the exponent of its growth from step ``N - 1`` to ``N`` (between 0 and 3)."""
    C, N = made.batch, made.horizon
    steps = coast[:, None] + np.arange(1, N + 1)[None, :]  # [C, N] from the last detection
    src = np.minimum(steps, N) - 1
    beyond = np.maximum(steps - N, 0).astype(float)  # [C, N] steps past the horizon
    rows = np.arange(C)[:, None]
    mean = made.mean_px[rows, src]  # [C, N, K, 2]
    cov = made.cov_px2[rows, src]  # [C, N, K, 2, 2]
    if N >= 2:
        velocity = made.mean_px[:, -1] - made.mean_px[:, -2]  # [C, K, 2] px/frame
        mean = mean + beyond[..., None, None] * velocity[:, None]
        last = np.trace(made.cov_px2[:, -1], axis1=-2, axis2=-1)  # [C, K]
        before = np.trace(made.cov_px2[:, -2], axis1=-2, axis2=-1)
        with np.errstate(divide='ignore', invalid='ignore'):
            power = np.log(last / before) / np.log(N / (N - 1.0))
        power = np.clip(np.nan_to_num(power, nan=2.0, posinf=3.0, neginf=0.0), 0.0, 3.0)
        factor = ((N + beyond[..., None]) / N) ** power[:, None, :]  # [C, N, K]
        cov = cov * factor[..., None, None]
    return Prediction(mean, cov, made.weight[rows, src])
