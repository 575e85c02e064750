"""``uav-predict evaluate``: arguments of :mod:`uav_predict.evaluation` (build the predictors,
cut the windows, score them, write the folder)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from uav_common.limits import check_seed
from uav_predict.commands.miss_options import add_miss_arguments, misses_from
from uav_predict.data.misses import Misses
from uav_predict.data.windows import HORIZONS, WindowConfig, cut_windows
from uav_predict.errors import EvaluationError
from uav_predict.evaluation import (
    DEFAULT_MODELS,
    build_predictors,
    check_evaluation_output,
    choose_examples,
    evaluate_predictors,
    load_tracks,
    write_outputs,
)
from uav_predict.metrics import HDR_SAMPLES, CalibrationRow, MetricRow
from uav_predict.predictors.base import Prediction
from uav_predict.predictors.kalman_tuned import oracle_notes
from uav_predict.predictors.mixture_reduction import FULL_MIXTURE, MAX_ANSWER_COMPONENTS
from uav_predict.predictors.registry import parse_names
from uav_predict.reacquisition import ReacquisitionRow, reacquisition_markdown
from uav_predict.self_scoring.report import CameraScore, self_score_line
from uav_predict.track_types import TrackerConfig


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``uav-predict evaluate``."""
    protocol = WindowConfig()
    parser.add_argument('--annotations', required=True, type=Path, metavar='DIR_OR_FILE',
                        help='Anti-UAV annotation file or folder, or a synthetic dataset '
                             'folder (one with a manifest.json)')
    parser.add_argument('--out', required=True, type=Path, metavar='OUT_DIR',
                        help='folder for metrics.csv, metrics.md, calibration.csv/.png and '
                             'examples/ (a new or empty folder, or see --overwrite)')
    parser.add_argument('--overwrite', action='store_true',
                        help="replace OUT_DIR if it holds an earlier evaluation's output (all "
                             'of it, old examples too); anything else in it is refused')
    parser.add_argument('--model', type=Path, default=None, metavar='MODEL_DIR',
                        help='trained RNN-MDN folder (default: the shipped model, if any)')
    parser.add_argument('--models', default=None,
                        help=f'comma-separated predictors (default: {",".join(DEFAULT_MODELS)}; '
                             'rnn_mdn is skipped with a warning when no model exists)')
    parser.add_argument('--stride', type=int, default=protocol.stride,
                        help='frames between windows')
    parser.add_argument('--clean-threshold', type=float, default=protocol.clean_threshold_px,
                        metavar='PX',
                        help='largest second difference in a clean window, px')
    parser.add_argument('--examples', type=int, default=6,
                        help='number of example PNGs (0 for none)')
    parser.add_argument('--seed', type=int, default=0,
                        help='seed for choosing examples, 0 to 2**63 - 1 (default 0)')
    parser.add_argument('--hdr-samples', type=int, default=HDR_SAMPLES, metavar='N',
                        help="Monte-Carlo draws per window for a mixture's HDR coverage and "
                             f'calibration curve, spread evenly over its components (default '
                             f'{HDR_SAMPLES}; more: less Monte-Carlo noise, proportionally '
                             'slower)')
    parser.add_argument('--answer-components', type=int,
                        default=TrackerConfig().answer_components, metavar='N',
                        help='score every forecast as the predictor answers it: each step '
                             "reduced to at most N Gaussians (moment-preserving; the node's "
                             'tracker.answer_components, default %(default)s; 0: the full '
                             'mixture)')
    add_miss_arguments(parser, 'from every predictor, never from the scored future (the '
                               'windows are those without misses)')
    parser.add_argument('--no-progress', action='store_true', help='no progress bars')


def _checked_options(args: argparse.Namespace) -> Misses | None:
    """The options that need more than argparse's checks; returns the misses to hide."""
    check_seed(args.seed)
    misses = misses_from(args)
    if args.examples < 0:
        msg = f'--examples={args.examples} is invalid: must be >= 0'
        raise EvaluationError(msg)
    if args.hdr_samples < 10:
        msg = f'--hdr-samples={args.hdr_samples} is invalid: must be >= 10'
        raise EvaluationError(msg)
    if not 0 <= args.answer_components <= MAX_ANSWER_COMPONENTS:
        msg = (f'--answer-components={args.answer_components} is invalid: must be in '
               f'0..{MAX_ANSWER_COMPONENTS} (0: the full mixture)')
        raise EvaluationError(msg)
    return misses


def _answer_note(components: int) -> str:
    """The line of ``metrics.md`` that says how the forecasts were scored."""
    if components == FULL_MIXTURE:
        return 'forecasts scored as full mixtures (--answer-components 0)'
    return (f'forecasts scored as answered: at most {components} Gaussians per step '
            '(moment-preserving reduction, --answer-components)')


def _print_rows(rows: list[MetricRow]) -> None:
    for row in rows:
        if row.horizon == max(HORIZONS):
            print(f'{row.model:>15s} {row.subset:>5s} FDE@{row.horizon} '
                  f'{row.fde_mean:8.2f} px  (median {row.fde_median:.2f}, NLL '
                  f'{row.nll_mean:.2f}, 1σ/2σ coverage {row.coverage_1sigma:.2f}/'
                  f'{row.coverage_2sigma:.2f}, HDR {row.hdr_coverage_1sigma:.2f}/'
                  f'{row.hdr_coverage_2sigma:.2f}, model share {row.model_share:.2f})')


def run(args: argparse.Namespace) -> int:
    """``uav-predict evaluate``."""
    misses = _checked_options(args)
    # before any data or model is loaded: a bad --out fails at once
    check_evaluation_output(args.out, overwrite=args.overwrite)
    explicit = args.models is not None
    names = parse_names(args.models) if explicit else list(DEFAULT_MODELS)
    predictors, notes = build_predictors(names, args.model, explicit, args.answer_components)
    for note in notes:
        print(f'uav-predict evaluate: warning: {note}', file=sys.stderr)
    tracks, source = load_tracks(args.annotations)
    protocol = WindowConfig()  # observed and future frames are not options
    windows = cut_windows(tracks, stride=args.stride, clean_threshold_px=args.clean_threshold)
    if len(windows) == 0:
        msg = (f'no windows in {args.annotations}: no track has {protocol.length} consecutive '
               'frames with the target present')
        raise EvaluationError(msg)
    clean = int(windows.clean.sum())
    print(f'{source}: {len(windows)} windows, {clean} clean '
          f'(stride {args.stride}, clean threshold {args.clean_threshold:g} px)')
    predictions: dict[str, Prediction] = {}
    calibration: list[CalibrationRow] = []
    self_scores: dict[str, list[CameraScore]] = {}
    reacquisition: list[ReacquisitionRow] = []
    rows = evaluate_predictors(predictors, windows, tracks=tracks, progress=not args.no_progress,
                               predictions=predictions, calibration=calibration,
                               hdr_samples=args.hdr_samples, self_scores=self_scores,
                               misses=misses, reacquisition=reacquisition,
                               answer_components=args.answer_components)
    own = [self_score_line(name, score.camera, score.summary())
           for name, scores in self_scores.items() for score in scores]
    oracle = oracle_notes(predictors)
    out: Path = args.out
    notes = [f'source: {source}', f'windows: {len(windows)} ({clean} clean), '
             f'{protocol.observed} observed + {protocol.future} future frames, stride '
             f'{args.stride}, clean threshold '
             f'{args.clean_threshold:g} px', _answer_note(args.answer_components), *notes,
             *oracle, *own]
    if misses is not None:
        notes.insert(2, f'missed detections: {misses.label} (seed {misses.seed}), hidden from '
                        'every predictor, never from the scored future')
    examples: np.ndarray | list[int] = (choose_examples(windows, args.examples, args.seed)
                                        if args.examples else [])
    write_outputs(out, rows=rows, calibration=calibration, notes=notes, windows=windows,
                  examples=examples, predictions=predictions, overwrite=args.overwrite,
                  progress=not args.no_progress,
                  sections=reacquisition_markdown(reacquisition))
    _print_rows(rows)
    for line in (*oracle, *own):
        print(line)
    print(f'wrote {out / "metrics.csv"}, {out / "metrics.md"}, {out / "calibration.csv"}, '
          f'{out / "calibration.png"} and {len(examples)} example(s)')
    return 0
