"""What the online tracker holds at each frame of a track, computed offline.

A track replayed frame by frame into :class:`uav_predict.tracker.Tracker` (one key, frames
one period apart, NaN for a frame without a detection) starts at its first detection, coasts
through up to ``max_coast`` missed frames in a row and ends at the next miss; the next
detection starts a new track. At every frame a track is alive it forecasts from its window:
the ``T`` frames up to its last detection plus those it coasted (``base`` frames instead of
``T`` while it is shorter than the model needs), never more than the track has. The model
answers when the track has ``T`` frames and its window two detections, the fallback
otherwise. :func:`replay_track` gives exactly that, so that ``uav-predict evaluate`` equals a
live replay with or without misses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TrackStream:
    """The frames of one replayed track at which the tracker forecasts.

    Attributes:
        frame: ``[M]`` the frames (indices into the replayed track), increasing.
        segment: ``[M]`` which of the tracks the replay started (0, 1, ...).
        index: ``[M]`` the frame's index within its track.
        coast: ``[M]`` frames since the last detection (0: the frame has one).
        rows: ``[M]`` frames of the window the forecast reads (ending at ``frame``).
        ready: ``[M]`` the model makes the forecast (else the fallback).
    """

    frame: np.ndarray
    segment: np.ndarray
    index: np.ndarray
    coast: np.ndarray
    rows: np.ndarray
    ready: np.ndarray

    def at(self, frames: np.ndarray) -> np.ndarray:
        """``[n]`` the position of each of ``frames`` in :attr:`frame`, -1 where the tracker
        had no live track."""
        pos = np.searchsorted(self.frame, frames)
        pos = np.minimum(pos, max(self.frame.size - 1, 0))
        found = (self.frame.size > 0) & (self.frame[pos] == frames)
        return np.where(found, pos, -1)

    def windows(self, track_px: np.ndarray, which: np.ndarray) -> np.ndarray:
        """``[n, width, 2]`` px the windows the forecasts ``which`` read (NaN: a missed
        frame, or before the window), ``width`` the widest of them."""
        rows = self.rows[which]
        width = int(rows.max()) if rows.size else 1
        index = self.frame[which][:, None] + np.arange(-width + 1, 1)[None, :]
        out = np.asarray(track_px, dtype=float)[np.maximum(index, 0)]
        out[np.arange(width)[None, :] < (width - rows)[:, None]] = np.nan
        return out


def replay_track(track_px: np.ndarray, *, model_frames: int | None, base: int,
                 max_coast: int, model_reads_gaps: bool = True) -> TrackStream:
    """The tracker's forecasts along ``track_px [F, 2]`` (NaN: no detection).

    Args:
        track_px: The replayed track.
        model_frames: ``T``, the frames the model reads (None: no model).
        base: Frames a detected track's fallback reads (the tracker's ``history``, at least
            ``T``).
        max_coast: The tracker's ``max_coast_frames``.
        model_reads_gaps: Whether the model reads windows with missed frames (else it
            answers only complete ones).
    """
    present = np.isfinite(np.asarray(track_px, dtype=float)).all(axis=1)
    F = present.size
    frame, segment, index, coast = [], [], [], []
    alive, run, start, number = False, 0, 0, -1
    for t in range(F):
        if present[t]:
            if not alive:
                alive, start, number = True, t, number + 1
            run = 0
        elif alive and run < max_coast:
            run += 1
        else:
            alive = False
            continue
        frame.append(t)
        segment.append(number)
        index.append(t - start)
        coast.append(run)
    frames = np.asarray(frame, dtype=np.int64)
    idx = np.asarray(index, dtype=np.int64)
    c = np.asarray(coast, dtype=np.int64)
    length = idx + 1
    ready = np.zeros(frames.size, dtype=bool)
    if model_frames is not None:
        ready = length >= model_frames
        seen = np.concatenate([[0], np.cumsum(present)])
        if not model_reads_gaps:
            ready &= seen[frames + 1] - seen[np.maximum(frames + 1 - model_frames, 0)] \
                == model_frames
        elif max_coast > 0 and ready.any():
            # two detections within the model's window (T frames up to the last detection)
            reach = np.minimum(length, model_frames + c)
            ready &= seen[frames + 1] - seen[frames + 1 - reach] >= 2
    rows = np.minimum(length, np.where(ready, model_frames or base, base) + c)
    return TrackStream(frames, np.asarray(segment, dtype=np.int64), idx, c, rows, ready)
