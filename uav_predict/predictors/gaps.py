"""Windows with missed detections: how every predictor reads a history with holes.

A window ``[B, L, 2]`` px has one row per camera frame, oldest first; a row of NaN is a frame
in which the target was not detected, and the last row is the current frame (NaN while the
track coasts). Every built-in predictor (``reads_gaps = True``) accepts such windows as long as
each track has a detection in it. The classical predictors use the detections they have, at
their frame times (:class:`~uav_predict.predictors.last_point.Detections`, every row at
once); the learned model reads a window with holes through :func:`bridged_forecast`: holes are
filled by linear interpolation (:func:`fill_holes`), and a track that coasts is forecast from
its last detection on. A model that also reads which frames were detected (``presence_input``)
is given its windows with the holes still NaN and fills them itself (``fill=False``). The
design and its calibration are in docs/MISSED_DETECTIONS.md.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from uav_predict.errors import UavPredictError
from uav_predict.predictors.base import ImageFrames, Prediction

#: ``forward(windows [B, T, 2] px, tracks [B]) -> Prediction``: forecasts of windows whose
#: holes are filled (NaN rows with ``fill=False``); ``tracks`` index the caller's batch, for
#: per-track image frames.
Forward = Callable[[np.ndarray, np.ndarray], Prediction]
#: ``complete(windows [B, T, 2] px, frames) -> Prediction``: a learned model's own predict
#: (of windows with NaN holes too, when called with ``fill=False``).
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
                      frames: ImageFrames | None, last_forecast: Prediction | None = None,
                      known: np.ndarray | None = None, *, fill: bool = True) -> Prediction:
    """A learned model's ``predict``: ``complete`` itself when the last ``T`` frames are all
    detected, else :func:`bridged_forecast` around it (``last_forecast``, ``known``,
    ``fill``: see there).

    Raises:
        UavPredictError: On a wrong shape or fewer than ``T`` frames, an infinite value, a
            half-NaN point or a track with no detection.
    """
    observed = checked_shape(observed_px, T, name)
    if np.isfinite(observed[:, -T:]).all():
        return complete(observed_px, frames)

    def forward(window: np.ndarray, tracks: np.ndarray) -> Prediction:
        return complete(window, frames.select(tracks) if frames is not None else None)

    return bridged_forecast(observed, T, forward, last_forecast, known, fill=fill)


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


def pattern_groups(present: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(first [U], inverse [B])``: a row of each distinct pattern of ``present [B, L]``
    and each row's pattern (``present[first][inverse] == present``), in no set order.

    Up to 62 frames a row is one integer (one sort of ``B`` numbers), longer rows are
    compared as bytes.
    """
    L = present.shape[1]
    if L <= 62:
        keys = present.astype(np.int64) @ (np.int64(1) << np.arange(L, dtype=np.int64))
    else:
        keys = np.packbits(present, axis=1)
    _, first, inverse = np.unique(keys, axis=0 if keys.ndim > 1 else None,
                                  return_index=True, return_inverse=True)
    return first, inverse.reshape(-1)


def trailing_misses(present: np.ndarray) -> np.ndarray:
    """``[B]`` frames since each track's last detection (0: the current frame has one)."""
    L = present.shape[1]
    last = L - 1 - np.argmax(present[:, ::-1], axis=1)
    return (L - 1 - last).astype(np.int64)


def _neighbours(present: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``[B, T]`` each frame's last detected frame at or before it (-1: none) and first at or
    after it (``T``: none), of ``present [B, T]``."""
    T = present.shape[1]
    t = np.arange(T)
    prev = np.maximum.accumulate(np.where(present, t, -1), axis=1)
    nxt = np.minimum.accumulate(np.where(present, t, T)[:, ::-1], axis=1)[:, ::-1]
    return prev, nxt


def fill_holes(window: np.ndarray, present: np.ndarray) -> np.ndarray:
    """``window [B, T, 2]`` with its missed frames filled: linear interpolation between
    detections, and constant velocity from the two nearest detections outside them (constant
    position with one detection). Detected rows are returned unchanged."""
    B, T, _ = window.shape
    t = np.arange(T)
    prev, nxt = _neighbours(present)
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


def fill_interior(window: np.ndarray) -> np.ndarray:
    """``window [B, W, 2]`` (NaN rows: missed frames) with the holes between two detections
    filled by linear interpolation; frames before a track's first detection or after its last
    stay NaN. Returns ``window`` itself when there is nothing to fill."""
    present = ~np.isnan(window[..., 0])
    W = window.shape[1]
    prev, nxt = _neighbours(present)
    rows, frames = np.nonzero(~present & (prev >= 0) & (nxt < W))
    if rows.size == 0:
        return window
    lo, hi = prev[rows, frames], nxt[rows, frames]
    frac = ((frames - lo) / (hi - lo))[:, None]
    out = window.copy()
    out[rows, frames] = window[rows, lo] + frac * (window[rows, hi] - window[rows, lo])
    return out


def _filled(window: np.ndarray, present: np.ndarray, fill: bool) -> np.ndarray:
    """``window [B, T, 2]`` with its frames not ``present`` filled (:func:`fill_holes`), or,
    unless ``fill``, NaN (a copy either way)."""
    if fill:
        return fill_holes(window, present)
    return np.where(present[..., None], window, np.nan)


def _shifted_window(observed: np.ndarray, present: np.ndarray, end: np.ndarray, T: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The ``T`` frames of each track ending at frame ``end [B]`` (earlier than the given
    context: missed), as ``(window [B, T, 2], present [B, T])``."""
    index = end[:, None] + np.arange(-T + 1, 1)  # [B, T]
    inside = index >= 0
    index = np.maximum(index, 0)
    rows = np.arange(observed.shape[0])[:, None]
    return observed[rows, index], present[rows, index] & inside


def bridged_forecast(observed: np.ndarray, T: int, forward: Forward,
                     last_forecast: Prediction | None = None,
                     known: np.ndarray | None = None, *, fill: bool = True) -> Prediction:
    """A learned model's forecast from a window that may have missed frames.

    ``forward`` forecasts complete ``T``-frame windows. A track detected in the current frame
    is forecast from its last ``T`` frames with the holes filled (:func:`fill_holes`). A track
    that has coasted ``c`` frames is forecast from its last detection (the ``T`` frames ending
    there, filled: the forecast ``F`` the model made at that detection): its step ``j`` is
    ``F``'s step ``c + j`` while ``c + j`` is within the horizon. The steps beyond come from a
    second forecast from the current frame, the coasted frames filled with ``F``'s means, its
    covariances widened by ``F``'s covariance at step ``c`` (the current position's
    uncertainty). With ``fill=False`` (a ``presence_input`` model) the holes reach ``forward``
    NaN, for the model to fill and mark; the coasted frames of the second window stay ``F``'s
    means, read as detected (a window always ends on a detected point, as in training).

    Args:
        observed: ``[B, L, 2]`` px, ``L >= T``, NaN rows for missed frames (see the module
            docstring); ``L - T`` frames before the ones used are context for a coasting
            track's window.
        T: Frames the model reads.
        forward: ``forward(windows [B', T, 2], tracks [B'])`` for the tracks given (an
            index array, for the per-track image frames).
        last_forecast: ``B`` forecasts, of which the rows ``known`` are ``F`` of coasting
            tracks, made at their last detection by this model (the online tracker keeps
            them): those tracks then need no second model call.
        known: ``[B]`` bool, see ``last_forecast``.
        fill: Fill the holes before ``forward`` (else NaN).
    """
    present = present_rows(observed, 'gap bridging')
    B, L, _ = observed.shape
    coast = trailing_misses(present)
    has = (np.zeros(B, dtype=bool) if known is None or last_forecast is None
           else np.asarray(known, dtype=bool) & (coast > 0))
    # first call: the windows up to the last detection, and the coasting tracks with a known
    # F already moved on to the current frame
    window, seen = _shifted_window(observed, present, L - 1 - coast, T)
    window = _filled(window, seen, fill)
    if has.any():
        assert last_forecast is not None
        window[has] = _moved_on(observed[has], present[has], coast[has],
                                last_forecast.select(np.flatnonzero(has)), T, fill)
    made = forward(window, np.arange(B))
    coasting = np.flatnonzero(coast > 0)
    if coasting.size == 0:
        return made
    first, second = made.select(coasting), made.select(coasting)
    todo = np.flatnonzero(~has[coasting])  # coasting without a known F: F is in made
    if has[coasting].any():
        assert last_forecast is not None
        first = _rows(first, np.flatnonzero(has[coasting]),
                      last_forecast.select(coasting[has[coasting]]))
    if todo.size:
        rows = coasting[todo]
        moved = _moved_on(observed[rows], present[rows], coast[rows], made.select(rows), T,
                          fill)
        second = _rows(second, todo, forward(moved, rows))
    return _rows(made, coasting, _joined(first, second, coast[coasting]))


def _rows(target: Prediction, rows: np.ndarray, values: Prediction) -> Prediction:
    """``target`` with its ``rows`` replaced by ``values``."""
    mean, cov, weight = target.mean_px.copy(), target.cov_px2.copy(), target.weight.copy()
    mean[rows], cov[rows], weight[rows] = values.mean_px, values.cov_px2, values.weight
    return Prediction(mean, cov, weight)


def _moved_on(observed: np.ndarray, present: np.ndarray, coast: np.ndarray,
              first: Prediction, T: int, fill: bool = True) -> np.ndarray:
    """``[C, T, 2]`` the windows ending at the current frame of coasting tracks, the coasted
    frames filled with their forecast ``first``'s means (constant velocity past its horizon)
    and the other holes interpolated (NaN unless ``fill``)."""
    N = first.horizon
    point = first.point_px()  # [C, N, 2] px
    C, L, _ = observed.shape
    step = np.arange(1, L + 1)
    velocity = (point[:, -1] - point[:, -2])[:, None, :] if N >= 2 else 0.0
    ahead = point[:, np.minimum(step, N) - 1] + np.maximum(step - N, 0)[None, :, None] * velocity
    since = np.arange(L)[None, :] - (L - 1 - coast)[:, None]  # [C, L] steps after detection
    filled = observed.copy()
    coasted = since > 0
    filled[coasted] = ahead[np.nonzero(coasted)[0], since[coasted] - 1]
    window, seen = _shifted_window(filled, present | coasted, np.full(C, L - 1), T)
    return _filled(window, seen, fill)


def _joined(first: Prediction, second: Prediction, coast: np.ndarray) -> Prediction:
    """Coasting forecasts: ``first``'s step ``c + j`` while within the horizon, then
    ``second``'s step ``j`` widened by ``first``'s covariance at step ``c``."""
    C, N = first.batch, first.horizon
    j = np.arange(1, N + 1)[None, :]
    own = coast[:, None] + j <= N  # [C, N]
    src = np.minimum(coast[:, None] + j, N) - 1
    rows = np.arange(C)[:, None]
    widen = first.moment_matched_cov_px2()[np.arange(C), np.minimum(coast, N) - 1]
    mean = np.where(own[..., None, None], first.mean_px[rows, src], second.mean_px)
    cov = np.where(own[..., None, None, None], first.cov_px2[rows, src],
                   second.cov_px2 + widen[:, None, None])
    weight = np.where(own[..., None], first.weight[rows, src], second.weight)
    return Prediction(mean, cov, weight)
