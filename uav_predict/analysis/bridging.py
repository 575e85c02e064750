"""Where to search for a target the detector lost: each predictor's forecast of the next
frame, scored by how many frames have passed since the last detection.

Usage: uav-predict bridging DATA [--model DIR] [--misses 0.2:3] [--draws 5] [--largest 6]
[--csv OUT.csv] [--plot OUT.png]

A tracker reads the forecast made at the previous frame to find the target in this one: that
forecast's first step is where to search, its spread how wide to gate. Right after a
detection the target is one frame away from a measured point; after a run of misses the
forecast has bridged several frames. :func:`search_errors` replays annotated tracks with
some detections hidden through :class:`~uav_predict.online.OnlinePredictor`, frame by frame
as a tracker feeds it (the hidden frames coast), and scores every frame whose truth is known
against the first step of each predictor's forecast from the frame before, and against the
last detection held. :func:`bridging_report` does it for ``uav-predict bridging``: the
learned model (self-scored, as the node runs it) and the Kalman filter, both coasting, on
several draws of hidden detections. Nothing here is used to train or choose a model.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from uav_common.files import atomic_write_text
from uav_predict.data.misses import Misses
from uav_predict.data.windows import track_and_frame
from uav_predict.errors import UavPredictError
from uav_predict.evaluation import load_tracks
from uav_predict.metrics import COVERAGE_PROBABILITIES, hdr_inside
from uav_predict.online import Forecast, OnlinePredictor

#: The name of the last detection, held, in :class:`SearchErrors`.
LAST_DETECTION = 'last detection'
#: The predictors of :func:`bridging_report`.
MODEL, FILTER = 'rnn_mdn', 'kalman_cv'


class Hides(Protocol):
    """Hides detections of a track (:class:`~uav_predict.data.misses.Misses`)."""

    def apply(self, name: str, track_px: np.ndarray) -> np.ndarray:
        """``track_px [F, 2]`` with the hidden frames NaN (a copy)."""
        ...


@dataclass(frozen=True)
class SearchErrors:
    """Scored frames of a replay (``S`` of them).

    Attributes:
        since: ``[S]`` frames since the last detection before the scored frame (1: the
            frame before was detected).
        detected: ``[S]`` the scored frame itself was detected (else it was hidden).
        error_px: Predictor name -> ``[S]`` distance of its point forecast for the frame
            (the mixture mean of the first step of its forecast from the frame before) from
            the truth; :data:`LAST_DETECTION` -> the last detection's distance.
        inside: Predictor name -> ``[S, 2]`` the truth lies in that first step's 68 % and
            95 % highest-density regions (:func:`~uav_predict.metrics.hdr_inside`).
    """

    since: np.ndarray
    detected: np.ndarray
    error_px: Mapping[str, np.ndarray]
    inside: Mapping[str, np.ndarray]


def search_errors(tracks: Sequence[Any], hides: Hides,
                  predictors: Mapping[str, Callable[[], OnlinePredictor]],
                  camera: str = 'camera') -> SearchErrors:
    """Replay ``tracks`` (annotated sequences, see
    :func:`~uav_predict.data.windows.track_and_frame`) with the detections ``hides`` hides
    through a fresh predictor of each of ``predictors`` (name -> factory), one track after
    another on one ``camera``, and score each frame with a known truth that a forecast was
    made for (module doc). Frames annotated absent are missed frames too."""
    made = {name: replayed_forecasts(tracks, hides, factory(), camera)
            for name, factory in predictors.items()}
    scored: list[tuple[int, bool, float]] = []  # (since, detected, last detection's error)
    truths: list[np.ndarray] = []
    used: dict[str, list[Forecast]] = {name: [] for name in predictors}
    for position, item in enumerate(tracks):
        name, truth_px, _ = track_and_frame(item, position)
        seen = np.isfinite(hides.apply(name, truth_px)).all(axis=1)
        last = -1
        for f in range(truth_px.shape[0]):
            forecasts = [made[p].get((position, f - 1)) for p in predictors]
            if last >= 0 and np.isfinite(truth_px[f]).all() and all(
                    m is not None for m in forecasts):
                scored.append((f - last, bool(seen[f]),
                               float(np.linalg.norm(truth_px[f] - truth_px[last]))))
                truths.append(truth_px[f])
                for p, forecast in zip(predictors, forecasts, strict=True):
                    assert forecast is not None
                    used[p].append(forecast)
            if seen[f]:
                last = f
    columns = np.array(scored, dtype=float).reshape(-1, 3)
    truth = np.array(truths, dtype=float).reshape(-1, 2)
    errors, inside = {}, {}
    for p, kept in used.items():
        errors[p], inside[p] = _first_steps(kept, truth)
    errors[LAST_DETECTION] = columns[:, 2]
    return SearchErrors(columns[:, 0].astype(np.int64), columns[:, 1].astype(bool), errors,
                        inside)


def replayed_forecasts(tracks: Sequence[Any], hides: Hides, predictor: OnlinePredictor,
                       camera: str = 'camera') -> dict[tuple[int, int], Forecast]:
    """``{(track, frame): forecast made there}`` of ``predictor`` replaying every track of
    ``tracks`` in order, with the detections ``hides`` hides (as :func:`search_errors`)."""
    out: dict[tuple[int, int], Forecast] = {}
    stamp = 0
    for position, item in enumerate(tracks):
        name, truth_px, _ = track_and_frame(item, position)
        shown = hides.apply(name, truth_px)
        for f, uv in enumerate(shown.tolist()):
            stamp += 33_333_333  # (a new track after the last: time only moves on)
            seen = all(np.isfinite(uv))
            forecasts = predictor.step(stamp, {position: uv} if seen else {}, camera)
            if position in forecasts:
                out[(position, f)] = forecasts[position]
        stamp += 10 * 10**9  # beyond any gap: the next track starts afresh
    return out


def _first_steps(forecasts: Sequence[Forecast], truth_px: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """``([S] point error px, [S, 2] inside the 68 % and 95 % highest-density regions)`` of
    the forecasts' first steps against ``truth_px [S, 2]`` (forecasts of one component count
    scored together: the model's, and the fallback's of short tracks)."""
    error = np.empty(len(forecasts))
    inside = np.zeros((len(forecasts), 2), dtype=bool)
    by_components: dict[int, list[int]] = {}
    for s, forecast in enumerate(forecasts):
        error[s] = float(np.linalg.norm(forecast.point_px[0] - truth_px[s]))
        by_components.setdefault(forecast.weight.shape[1], []).append(s)
    for rows in by_components.values():
        inside[rows] = hdr_inside(np.stack([forecasts[s].mean_px[0] for s in rows]),
                                  np.stack([forecasts[s].cov_px2[0] for s in rows]),
                                  np.stack([forecasts[s].weight[0] for s in rows]),
                                  truth_px[rows], COVERAGE_PROBABILITIES)
    return error, inside


@dataclass(frozen=True)
class BridgingReport:
    """:func:`search_errors` of several draws of hidden detections on one data set.

    Attributes:
        source: What was replayed, in words.
        misses: The draws (one :class:`~uav_predict.data.misses.Misses` each).
        runs: Their search errors, in the same order.
        largest: The most frames since the last detection reported on their own.
    """

    source: str
    misses: Sequence[Misses]
    runs: Sequence[SearchErrors]
    largest: int

    def table(self) -> dict[str, np.ndarray]:
        """Row name -> ``[largest]`` value per frames since the last detection (1 ..
        ``largest``), over every draw: ``frames``, each predictor's mean error (px) and, for
        the model and the filter, the share of truths in the 68 % and 95 % regions."""
        since = np.concatenate([r.since for r in self.runs])
        bins = [since == s for s in range(1, self.largest + 1)]
        rows: dict[str, np.ndarray] = {'frames': np.array([b.sum() for b in bins])}

        def per_bin(values: np.ndarray) -> np.ndarray:
            return np.array([values[b].mean() if b.any() else np.nan for b in bins])

        for name in self.runs[0].error_px:
            rows[f'{name} mean px'] = per_bin(np.concatenate([r.error_px[name]
                                                              for r in self.runs]))
        for name in self.runs[0].inside:
            inside = np.concatenate([r.inside[name] for r in self.runs])
            rows[f'{name} in 68 %'] = per_bin(inside[:, 0].astype(float))
            rows[f'{name} in 95 %'] = per_bin(inside[:, 1].astype(float))
        return rows

    def lines(self) -> list[str]:
        """The report as printed: what was replayed and the table."""
        first = self.misses[0]
        burst = (f' in bursts of mean {first.mean_burst:g} frames' if first.mean_burst
                 else ' independently')
        seeds = [m.seed for m in self.misses]
        out = [f'{self.source}: {100 * first.rate:g} % of the detections hidden{burst}, '
               f'{len(seeds)} draw(s) (miss seeds {seeds[0]}-{seeds[-1]})',
               'where to search at a frame: the first step of the forecast from the frame '
               'before (mean distance to the truth; share of truths in its regions)',
               f'{"frames since the last detection":34s}'
               + ''.join(f'{s:>8d}' for s in range(1, self.largest + 1))]
        for name, values in self.table().items():
            cells = ''.join(f'{v:8d}' if name == 'frames' else f'{v:8.3f}'
                            for v in values.tolist())
            out.append(f'{name:34s}{cells}')
        return out

    def csv_text(self) -> str:
        """The table as CSV: one row per frames-since value, a column per row name."""
        table = self.table()
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator='\n')
        writer.writerow(['frames_since_detection', *table])
        for s in range(self.largest):
            writer.writerow([s + 1, *(repr(float(v)) if name != 'frames' else int(v)
                                      for name, v in ((n, table[n][s]) for n in table))])
        return buffer.getvalue()

    def write_csv(self, path: str | Path) -> None:
        """:meth:`csv_text`, written atomically."""
        atomic_write_text(Path(path), self.csv_text())


def bridging_report(path: str | Path, *, model_dir: str | Path | None = None,
                    misses: str = '0.2:3', draws: int = 5, largest: int = 6) -> BridgingReport:
    """The search errors of the learned model (self-scored) and the Kalman filter, both
    coasting, on the tracks under ``path`` (annotations or a synthetic dataset) with
    detections hidden as ``misses`` says (``RATE[:MEAN_BURST]``), for miss seeds ``0 ..
    draws - 1``; every track on one camera, as one bag replayed through the node.

    Raises:
        UavPredictError: On a bad ``misses``, ``draws`` or ``largest``, or a model that
            cannot be loaded.
    """
    if draws < 1 or largest < 1:
        msg = f'draws and largest must be at least 1, got {draws} and {largest}'
        raise UavPredictError(msg)
    hidden = [Misses.parse(misses, seed=seed) for seed in range(draws)]
    tracks, source = load_tracks(path)
    model = OnlinePredictor.load(model_dir)
    if not model.uses_model:
        msg = f'no learned model to score: {model.description}'
        raise UavPredictError(msg)
    factories = {MODEL: lambda: OnlinePredictor(model.tracker.model, model.tracker.fallback),
                 FILTER: lambda: OnlinePredictor(None, model.tracker.fallback)}
    return BridgingReport(source, hidden, [search_errors(tracks, h, factories)
                                           for h in hidden], largest)
