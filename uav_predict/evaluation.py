"""Score every predictor on the same windows, write the tables (``uav-predict evaluate``).

The protocol is the one in :mod:`uav_predict.data.windows` (8 observed + 12 future frames, target
present throughout, a window every 5 frames within each run of present frames, FDE/ADE/NLL/
coverage at 8, 10 and 12 frames on ``all`` and ``clean`` windows); the metrics are those of
:mod:`uav_predict.metrics`. The input is real annotations (a file or folder, see
:mod:`uav_predict.data.annotations`) or a synthetic dataset folder (one holding a uav_synth
``manifest.json``), so held-out synthetic data is scored the same way.

Outputs in ``OUT_DIR``: ``metrics.csv`` (columns :data:`uav_predict.metrics.METRIC_COLUMNS`),
``metrics.md`` (the paper's table plus the extended metrics), ``calibration.csv`` (columns
:data:`uav_predict.metrics.CALIBRATION_COLUMNS`: HDR coverage at nominal levels 10-99 %) with
``calibration.png`` (the curves at 12 frames) and ``examples/example_NN.png`` (a few windows
with every model's predictions). They are written as one folder that appears only when
complete (:func:`uav_common.files.atomic_directory`). A non-empty ``OUT_DIR`` is refused unless
``--overwrite``, and then replaced as a whole (no stale example of an earlier run stays) only
if it is an evaluation's output (:data:`EVALUATION_OUTPUT`); it is checked before anything
is loaded.

The core is :func:`evaluate_predictors` (predict + score), which the ROS evaluator mirrors by
calling :func:`uav_predict.metrics.score_predictions` on predictions collected over DDS.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from uav_common.files import atomic_directory, atomic_write_text
from uav_common.output_checks import OutputKind, check_output_folder
from uav_predict.data.annotations import printable_name, read_annotations
from uav_predict.data.misses import Misses
from uav_predict.data.stream import replay_track
from uav_predict.data.synthetic import is_synthetic_dataset, load_synthetic_dataset
from uav_predict.data.windows import HORIZONS, Windows, track_and_frame
from uav_predict.errors import EvaluationError
from uav_predict.metrics import (
    CALIBRATION_COLUMNS,
    HDR_SAMPLES,
    METRIC_COLUMNS,
    CalibrationRow,
    MetricRow,
    rows_to_csv,
    score_predictions,
)
from uav_predict.predictors.base import (
    ImageFrames,
    Prediction,
    Predictor,
    is_learned,
    stack_predictions,
    uses_image_position,
)
from uav_predict.predictors.gaps import reads_gaps
from uav_predict.predictors.kalman_tuned import tune_oracles
from uav_predict.predictors.mixture_reduction import DEFAULT_ANSWER_COMPONENTS, reduce_mixture
from uav_predict.predictors.registry import (
    RAW_MODEL_NAME,
    build_predictor,
    default_model_dir,
)
from uav_predict.reacquisition import (
    ReacquisitionRow,
    RealGap,
    reacquisition_rows,
    real_gaps,
)
from uav_predict.self_scoring.offline import ScoredForecasts, SelfScoredModel
from uav_predict.self_scoring.report import CameraScore
from uav_predict.track_types import TrackerConfig

LOG = logging.getLogger(__name__)

DEFAULT_MODELS = ('rnn_mdn', 'rnn_mdn_raw', 'kalman_cv', 'kalman_cv_tuned', 'linear',
                  'last_point')
METRICS_FILE = 'metrics.csv'


def _is_metrics_csv(path: Path) -> bool:
    with path.open(encoding='utf-8') as handle:
        header = handle.readline().strip().split(',')
    return header[:3] == list(METRIC_COLUMNS[:3])


#: An evaluation's output folder, offline (``uav-predict evaluate``: metrics, calibration and
#: ``examples/``) or live (the evaluator node: metrics, calibration and ``missing.csv``): what
#: ``--overwrite`` (node parameter ``overwrite``) may replace, as a whole.
EVALUATION_OUTPUT = OutputKind(
    'evaluation', METRICS_FILE,
    (METRICS_FILE, 'metrics.md', 'calibration.csv', 'calibration.png', 'missing.csv',
     'examples'),
    _is_metrics_csv)


def check_evaluation_output(path: str | Path, *, overwrite: bool) -> Path:
    """Refuse at once an output folder :func:`atomic_directory` would refuse at the end.

    Raises:
        OutputError: See :func:`uav_common.output_checks.check_output_folder`.
    """
    return check_output_folder(path, EVALUATION_OUTPUT, overwrite=overwrite)


def load_tracks(path: str | Path) -> tuple[list[Any], str]:
    """The tracks under ``path`` and a description of the source.

    A folder with a dataset manifest is a synthetic dataset
    (:func:`uav_predict.data.synthetic.load_synthetic_dataset`); anything else is read as
    annotations.

    Raises:
        AnnotationError: For missing or malformed annotations.
        DatasetFormatError: For a corrupt synthetic dataset.
    """
    path = Path(path)
    shown = printable_name(str(path))  # the description is written to metrics.md
    if is_synthetic_dataset(path):
        dataset = load_synthetic_dataset(path)
        return list(dataset), f'synthetic dataset {shown} ({len(dataset)} trajectories)'
    sequences = read_annotations(path)
    return sequences, f'annotations {shown} ({len(sequences)} sequences)'


def predict_windows(predictor: Predictor, observed_px: np.ndarray, *,
                    frames: ImageFrames | None = None, batch_size: int = 4096,
                    progress: bool = False) -> Prediction:
    """``predictor`` on ``[W, O, 2]`` windows, in batches, as one :class:`Prediction`.

    ``frames``: the windows' image frames, passed on to a predictor that uses the image
    position (see :class:`~uav_predict.predictors.base.ImageFrames`); any other predictor is
    called as ``predict(observed)``, so one written before the argument existed still works.

    Raises:
        EvaluationError: If the windows are shorter than the predictor needs.
    """
    W, observed = observed_px.shape[0], observed_px.shape[1]
    if observed < predictor.min_observations:
        msg = (f'{predictor.name} needs {predictor.min_observations} observed points, the '
               f'windows have {observed}')
        raise EvaluationError(msg)
    parts = []
    starts = range(0, W, batch_size)
    for start in tqdm(starts, desc=predictor.name, unit='batch', leave=False,
                      disable=not progress or len(starts) < 2):
        batch = slice(start, start + batch_size)
        if frames is not None and uses_image_position(predictor):
            parts.append(predictor.predict(observed_px[batch], frames.select(batch)))
        else:
            parts.append(predictor.predict(observed_px[batch]))
    return Prediction(np.concatenate([p.mean_px for p in parts]),
                      np.concatenate([p.cov_px2 for p in parts]),
                      np.concatenate([p.weight for p in parts]))


def evaluate_predictors(predictors: Sequence[Predictor | SelfScoredModel], windows: Windows, *,
                        tracks: Sequence[Any] | None = None,
                        horizons: Sequence[int] = HORIZONS, progress: bool = False,
                        predictions: dict[str, Prediction] | None = None,
                        calibration: list[CalibrationRow] | None = None,
                        hdr_samples: int = HDR_SAMPLES,
                        self_scores: dict[str, list[CameraScore]] | None = None,
                        misses: Misses | None = None,
                        reacquisition: list[ReacquisitionRow] | None = None,
                        answer_components: int = DEFAULT_ANSWER_COMPONENTS
                        ) -> list[MetricRow]:
    """Run every predictor on the same windows and score it (the ``metrics.csv`` rows).

    A ``SelfScoredModel`` forecasts the ``tracks`` (what ``windows`` were cut from) frame by
    frame, as the node does; the oracle ``kalman_cv_tuned`` is first tuned on the windows.
    With ``misses``, detections are hidden from every predictor (never from the truth) and a
    window's forecast is what the online tracker makes at its last frame
    (:func:`online_windows`). ``predictions``, ``calibration``, ``self_scores`` and
    ``reacquisition``, if given, are filled with each model's predictions, calibration curves,
    self-scored measure at the end of the replay and error at re-acquisition after the real
    gaps of ``tracks`` (without ``misses``; :mod:`uav_predict.reacquisition`).
    Every predictor's forecasts are scored as the tracker answers them: reduced to at most
    ``answer_components`` Gaussians per step (0: the full mixtures; a ``SelfScoredModel``
    reduces its own, by its ``answer_components``).

    Raises:
        EvaluationError: On zero windows, no ``tracks`` where needed, unscorable predictions.
    """
    _check_inputs(predictors, windows, tracks, misses)
    rows: list[MetricRow] = []
    frames, keys = windows.frames(), windows.keys()
    online, gaps, at_gaps = _replayed_inputs(predictors, windows, tracks, misses,
                                             reacquisition is not None)
    tune_oracles(predictors, windows.observed_px if online is None else online.observed_px,
                 windows.future_px, max(horizons), windows.clean)
    for predictor in tqdm(predictors, desc='models', unit='model', disable=not progress):
        from_model: np.ndarray | None
        if isinstance(predictor, SelfScoredModel):
            assert tracks is not None
            made, scores = _self_scored(predictor, tracks, windows, misses, gaps, progress)
            prediction, from_model = made.prediction, made.from_model
            if self_scores is not None:
                self_scores[predictor.name] = scores
            if made.also is not None and reacquisition is not None:
                reacquisition += reacquisition_rows(predictor.name, gaps,
                                                    made.also.point_px()[:, 0])
        else:
            prediction, from_model = _raw_forecasts(predictor, windows, online, frames, progress)
            prediction = reduce_mixture(prediction, answer_components)
            if at_gaps is not None and reacquisition is not None \
                    and not uses_image_position(predictor):
                point = _predict_online(predictor, at_gaps, None, False)[0].point_px()[:, 0]
                reacquisition += reacquisition_rows(predictor.name, gaps, point)
        rows += score_predictions(predictor.name, prediction, windows.future_px,
                                  windows.clean, horizons, calibration=calibration, keys=keys,
                                  hdr_samples=hdr_samples, from_model=from_model)
        if predictions is not None:
            predictions[predictor.name] = prediction
    return rows


def _check_inputs(predictors: Sequence[Predictor | SelfScoredModel], windows: Windows,
                  tracks: Sequence[Any] | None, misses: Misses | None) -> None:
    """Raise :class:`EvaluationError` on zero windows, or no ``tracks`` where needed."""
    if len(windows) == 0:
        msg = 'no windows to evaluate (every track is shorter than a window)'
        raise EvaluationError(msg)
    if (misses is not None or any(isinstance(p, SelfScoredModel) for p in predictors)) \
            and tracks is None:
        msg = 'a self-scored model or --misses needs the tracks, not only windows'
        raise EvaluationError(msg)


def _replayed_inputs(predictors: Sequence[Predictor | SelfScoredModel], windows: Windows,
                     tracks: Sequence[Any] | None, misses: Misses | None, want_gaps: bool
                     ) -> tuple[OnlineWindows | None, list[RealGap], OnlineWindows | None]:
    """What the online tracker reads: at the windows' last frames with ``misses`` (None
    without), and the real gaps of ``tracks`` with their inputs (only if ``want_gaps`` and
    no ``misses``)."""
    learned = [p for p in predictors if is_learned(p)]
    model_frames = max((p.min_observations for p in learned),
                       default=windows.observed_px.shape[1])
    gap_reading = all(reads_gaps(p) for p in learned)
    online = None
    if misses is not None and tracks is not None:
        online = online_windows(tracks, windows.sequence,
                                windows.start_frame + windows.observed_px.shape[1] - 1, misses,
                                model_frames, model_reads_gaps=gap_reading)
    # the real gaps of the annotations (a run without synthetic misses)
    gaps = (real_gaps(tracks, TrackerConfig().max_coast_frames)
            if tracks is not None and want_gaps and misses is None else [])
    at_gaps = (online_windows(tracks, np.array([g.sequence for g in gaps]),
                              np.array([g.last_missed for g in gaps]), None, model_frames,
                              model_reads_gaps=gap_reading) if gaps and tracks else None)
    return online, gaps, at_gaps


def _self_scored(predictor: SelfScoredModel, tracks: Sequence[Any], windows: Windows,
                 misses: Misses | None, gaps: list[RealGap], progress: bool
                 ) -> tuple[ScoredForecasts, list[CameraScore]]:
    """The self-scored replay's forecasts (at the real ``gaps`` too) and its own measure."""
    scoring = predictor.new_scoring()
    made = predictor.predict_windows(tracks, windows, scoring, misses,
                                     [(g.sequence, g.last_missed) for g in gaps], progress)
    return made, scoring.camera_scores()


def _raw_forecasts(predictor: Predictor, windows: Windows, online: OnlineWindows | None,
                   frames: ImageFrames | None, progress: bool
                   ) -> tuple[Prediction, np.ndarray | None]:
    """A predictor's own forecasts of the windows (of the tracker's inputs with misses), and
    which of them a learned model made."""
    if online is not None:
        return _predict_online(predictor, online, frames, progress)
    prediction = predict_windows(predictor, windows.observed_px, frames=frames,
                                 progress=progress)
    return prediction, (np.ones(len(windows), bool) if is_learned(predictor) else None)


@dataclass(frozen=True)
class OnlineWindows:
    """What the online tracker reads at each window's last observed frame (with misses).

    Attributes:
        observed_px: ``[W, width, 2]`` px, each window's input (NaN: missed, or before it).
        ready: ``[W]`` the learned model makes that forecast (else the fallback).
    """

    observed_px: np.ndarray
    ready: np.ndarray


def online_windows(tracks: Sequence[Any], sequence: np.ndarray, frame: np.ndarray,
                   misses: Misses | None, model_frames: int,
                   tracker: TrackerConfig | None = None,
                   model_reads_gaps: bool = True) -> OnlineWindows:
    """The input of the forecast the tracker makes at frame ``frame[i]`` of track
    ``sequence[i]``, replaying every track with ``misses``
    (:func:`uav_predict.data.stream.replay_track`).

    Raises:
        EvaluationError: If a sequence is not among ``tracks``, or no track is live there.
    """
    settings = tracker or TrackerConfig()
    base = max(settings.history, model_frames)
    found = np.zeros(len(sequence), dtype=bool)
    parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    for position, item in enumerate(tracks):
        name, track_px, _ = track_and_frame(item, position)
        mine = np.flatnonzero(sequence == name)
        if mine.size == 0:
            continue
        hidden = track_px if misses is None else misses.apply(name, track_px)
        stream = replay_track(hidden, model_frames=model_frames, base=base,
                              max_coast=settings.max_coast_frames,
                              model_reads_gaps=model_reads_gaps)
        at = stream.at(frame[mine])
        if (at < 0).any():
            msg = f'{name}: no live track at frame {int(frame[mine][at < 0][0])}'
            raise EvaluationError(msg)
        parts.append((mine, stream.windows(hidden, at), stream.ready[at]))
        found[mine] = True
    if not found.all():
        msg = f'{int((~found).sum())} window(s) were not cut from the tracks given'
        raise EvaluationError(msg)
    width = max((p[1].shape[1] for p in parts), default=1)
    observed = np.full((len(sequence), width, 2), np.nan)
    ready = np.zeros(len(sequence), dtype=bool)
    for mine, window, is_ready in parts:
        observed[mine, width - window.shape[1]:] = window
        ready[mine] = is_ready
    return OnlineWindows(observed, ready)


def _predict_online(predictor: Predictor, online: OnlineWindows, frames: ImageFrames | None,
                    progress: bool) -> tuple[Prediction, np.ndarray | None]:
    """``predictor``'s forecasts of the tracker's inputs ``online``: a learned one makes
    those of the model-ready windows, the Kalman filter the others (as in the tracker)."""
    if not is_learned(predictor):
        return predict_windows(predictor, online.observed_px, progress=progress), None
    ready = np.flatnonzero(online.ready)
    short = np.flatnonzero(~online.ready)
    parts, order = [], []
    if ready.size:
        parts.append(predict_windows(predictor, online.observed_px[ready],
                                     frames=frames.select(ready) if frames else None,
                                     progress=progress))
        order.append(ready)
    if short.size:
        fallback = build_predictor('kalman_cv', horizon=predictor.horizon)
        parts.append(fallback.predict(online.observed_px[short]))
        order.append(short)
    stacked = stack_predictions(parts)
    inverse = np.argsort(np.concatenate(order))
    return stacked.select(inverse), online.ready.copy()


def choose_examples(windows: Windows, count: int, seed: int) -> np.ndarray:
    """Up to ``count`` window indices from different sequences where possible, reproducible."""
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(windows))
    chosen: list[int] = []
    seen: set[str] = set()
    for i in order:  # first pass: one per sequence
        if len(chosen) == count:
            break
        if windows.sequence[i] not in seen:
            seen.add(windows.sequence[i])
            chosen.append(int(i))
    for i in order:
        if len(chosen) >= count:
            break
        if int(i) not in chosen:
            chosen.append(int(i))
    return np.asarray(sorted(chosen), dtype=np.int64)


def build_predictors(names: Sequence[str], model_dir: Path | None, explicit: bool,
                     answer_components: int = DEFAULT_ANSWER_COMPONENTS
                     ) -> tuple[list[Predictor | SelfScoredModel], list[str]]:
    """The predictors named, and notes on any that were skipped.

    ``rnn_mdn`` is the model self-scored against the Kalman filter, as the predictor node
    runs it (answering with at most ``answer_components`` Gaussians per step, 0: the full
    mixture); ``rnn_mdn_raw`` the model's own forecasts. Without ``model_dir`` and without a
    shipped model, these two are skipped (with a note) unless ``explicit`` (the names were
    given by the user), when building them raises.
    """
    predictors: list[Predictor | SelfScoredModel] = []
    notes: list[str] = []
    for name in names:
        if name in ('rnn_mdn', RAW_MODEL_NAME) and model_dir is None \
                and default_model_dir() is None and not explicit:
            notes.append(f'{name} skipped: no --model given and no default model shipped')
            continue
        predictor = build_predictor(name, model_dir=model_dir)
        if name == 'rnn_mdn':  # the node's default: self-scored against the Kalman filter
            predictors.append(SelfScoredModel(
                predictor, build_predictor('kalman_cv', horizon=predictor.horizon),
                answer_components=answer_components))
        else:
            predictors.append(predictor)
    return predictors, notes



def write_outputs(out: Path, *, rows: Sequence[MetricRow],
                  calibration: Sequence[CalibrationRow], notes: Sequence[str],
                  windows: Windows, examples: Sequence[int] | np.ndarray,
                  predictions: dict[str, Prediction], overwrite: bool = False,
                  progress: bool = True, sections: Sequence[str] = ()) -> None:
    """Write the evaluation folder ``out`` as a whole (see the module docstring).

    Args:
        rows, calibration: From :func:`evaluate_predictors`.
        notes: Lines for ``metrics.md``.
        windows, predictions: The scored windows and each model's predictions on them.
        examples: Indices of the windows drawn as ``examples/example_NN.png``.
        overwrite: Replace an earlier evaluation's output (see :data:`EVALUATION_OUTPUT`).
        progress: A progress bar over the examples.
        sections: Markdown lines appended to ``metrics.md``.
    """
    # The figures need matplotlib: imported here, so that scoring alone does not load it.
    from uav_predict.evaluation_figures import metrics_markdown, plot_calibration, plot_example

    with atomic_directory(out, EVALUATION_OUTPUT, overwrite=overwrite) as tmp:
        atomic_write_text(tmp / METRICS_FILE, rows_to_csv(rows))
        atomic_write_text(tmp / 'calibration.csv',
                          rows_to_csv(calibration, CALIBRATION_COLUMNS))
        plot_calibration(tmp / 'calibration.png', calibration)
        report = metrics_markdown(rows, notes=notes)
        if sections:
            report = report.rstrip('\n') + '\n\n' + '\n'.join(sections)
        atomic_write_text(tmp / 'metrics.md', report)
        for number, index in enumerate(tqdm(examples, desc='examples', unit='png',
                                            disable=not progress or len(examples) < 2)):
            plot_example(tmp / 'examples' / f'example_{number:02d}.png', windows, int(index),
                         predictions)
