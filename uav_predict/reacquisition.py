"""Re-acquisition after the real gaps of annotated tracks: where each predictor expected the
target when it is seen again.

A real gap is a run of frames annotated absent, with the target present before and after it
and no longer than the tracker's ``max_coast_frames`` (a longer one ends the track). The
online tracker coasts through it; the forecast made at the gap's last frame (coasting ``g``
frames) says, at its step 1, where the target will be at the frame it is seen again. Its
error there, per gap length, is the re-acquisition table of ``uav-predict evaluate``'s
``metrics.md`` (docs/MISSED_DETECTIONS.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from uav_predict.data.windows import track_and_frame

#: The gap lengths pooled in one row of the table, frames (inclusive).
GAP_BUCKETS = ((1, 1), (2, 2), (3, 5), (6, 12))


@dataclass(frozen=True)
class RealGap:
    """One real gap of an annotated track.

    Attributes:
        sequence: The track's name.
        last_missed: Index of the gap's last frame (the coasting forecast is made there).
        frames: The gap's length.
        truth_px: ``[2]`` the position at re-acquisition (the frame after the gap).
    """

    sequence: str
    last_missed: int
    frames: int
    truth_px: np.ndarray


def real_gaps(tracks: Sequence[Any], max_coast: int) -> list[RealGap]:
    """The real gaps of ``tracks`` that a live track coasts through (see the module
    docstring), in track and frame order."""
    out = []
    for position, item in enumerate(tracks):
        name, track_px, _ = track_and_frame(item, position)
        present = np.isfinite(track_px).all(axis=1)
        edges = np.flatnonzero(np.diff(np.concatenate([[1], present.astype(np.int8), [1]])))
        for start, end in zip(edges[0::2].tolist(), edges[1::2].tolist(), strict=True):
            if start > 0 and end < present.size and end - start <= max_coast:
                out.append(RealGap(name, end - 1, end - start, track_px[end].copy()))
    return out


@dataclass(frozen=True)
class ReacquisitionRow:
    """One cell group of the table: a predictor on the gaps of one length bucket.

    Attributes:
        model: Predictor name.
        gap: The bucket, ``1`` or ``3-5`` frames.
        gaps: Gaps in it.
        error_mean: Mean distance of the forecast's step 1 from the re-acquired position, px.
        error_median: Its median, px.
    """

    model: str
    gap: str
    gaps: int
    error_mean: float
    error_median: float


def reacquisition_rows(model: str, gaps: Sequence[RealGap], point_px: np.ndarray
                       ) -> list[ReacquisitionRow]:
    """The rows of ``model`` whose forecasts at the ``gaps`` have step-1 points
    ``point_px [G, 2]`` (one row per non-empty bucket)."""
    if not gaps:
        return []
    frames = np.array([g.frames for g in gaps])
    truth = np.stack([g.truth_px for g in gaps])
    error = np.hypot(*(np.asarray(point_px) - truth).T)
    rows = []
    for low, high in GAP_BUCKETS:
        mask = (frames >= low) & (frames <= high)
        if mask.any():
            label = str(low) if low == high else f'{low}-{high}'
            rows.append(ReacquisitionRow(model, label, int(mask.sum()),
                                         float(error[mask].mean()),
                                         float(np.median(error[mask]))))
    return rows


def reacquisition_markdown(rows: Sequence[ReacquisitionRow]) -> list[str]:
    """The table as markdown lines (none without rows)."""
    if not rows:
        return []
    models = list(dict.fromkeys(r.model for r in rows))
    buckets = list(dict.fromkeys(r.gap for r in rows))
    by_key = {(r.model, r.gap): r for r in rows}
    lines = ['## Re-acquisition after real gaps', '',
             'Error of the coasting forecast made at the last frame of a gap (frames annotated '
             'absent), at the frame the target is seen again; mean / median px.', '',
             '| gap (frames) | gaps | ' + ' | '.join(models) + ' |',
             '|' + '---|' * (len(models) + 2)]
    for bucket in buckets:
        count = next(r.gaps for r in rows if r.gap == bucket)
        cells = [f'{by_key[(m, bucket)].error_mean:.2f} / {by_key[(m, bucket)].error_median:.2f}'
                 if (m, bucket) in by_key else '' for m in models]
        lines.append(f'| {bucket} | {count} | ' + ' | '.join(cells) + ' |')
    lines.append('')
    return lines
