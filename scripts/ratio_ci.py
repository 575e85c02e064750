"""FDE ratio of two models with a block-bootstrap confidence interval: is a difference real?

Usage: python scripts/ratio_ci.py DATA [DATA ...] [--model MODEL_DIR] [--models rnn_mdn,kalman_cv]
[--reference-model MODEL_DIR] [--block 4] [--draws 2000] [--seed 0]

``--reference-model`` gives the second predictor its own model folder, so two trained models
are compared: ``--models rnn_mdn,rnn_mdn --model NEW --reference-model OLD``.

DATA is an Anti-UAV annotation file or folder, or a uav_synth dataset folder; windows are the
evaluation protocol's (8 observed + 12 future frames, stride 5). Windows of one sequence overlap
(a window every 5 frames, 20 frames long), so they are not independent: the bootstrap resamples
*blocks* of ``--block`` consecutive windows of one sequence (4 x 5 = 20 frames, one window
length, by default), which keeps the correlation between neighbouring windows inside a
block; ``--block 0`` resamples whole sequences (more conservative: it also keeps what one
sequence has in common, its camera, target and annotator).
Printed per subset (all, clean) and horizon (8, 10, 12): the ratio of mean FDEs, first model
over second, its 2.5-97.5 % bootstrap interval, the share of draws in which the first model is
better (ratio < 1), and the number of blocks. A diagnostic; it never fits anything.
"""

from __future__ import annotations

import argparse

import numpy as np

from uav_predict.errors import UavPredictError
from uav_predict.evaluation import load_tracks, predict_windows
from uav_predict.predictors.base import Predictor
from uav_predict.predictors.registry import build_predictor, parse_names
from uav_predict.windows import HORIZONS, Windows, cut_windows
from uav_synth.errors import UavSynthError


def blocks_of(windows: Windows, index: np.ndarray, size: int) -> list[np.ndarray]:
    """``index`` (window numbers) cut into runs of ``size`` consecutive windows per sequence
    (``size`` 0: one block per sequence)."""
    blocks = []
    for sequence in dict.fromkeys(windows.sequence[index]):
        mine = index[windows.sequence[index] == sequence]
        mine = mine[np.argsort(windows.start_frame[mine], kind='stable')]
        step = size or mine.size
        blocks += [mine[i:i + step] for i in range(0, mine.size, step)]
    return blocks


def bootstrap_ratio(errors: np.ndarray, reference: np.ndarray, blocks: list[np.ndarray],
                    draws: int, rng: np.random.Generator) -> np.ndarray:
    """``[draws]`` ratios of mean errors over block-resampled windows."""
    ratios = np.empty(draws)
    for d in range(draws):
        chosen = np.concatenate([blocks[i] for i in rng.integers(0, len(blocks), len(blocks))])
        ratios[d] = errors[chosen].mean() / reference[chosen].mean()
    return ratios


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('data', nargs='+')
    parser.add_argument('--model', help='model folder for rnn_mdn (default: the shipped one)')
    parser.add_argument('--models', default='rnn_mdn,kalman_cv',
                        help='two predictors: the one compared, then the reference')
    parser.add_argument('--reference-model',
                        help='model folder for the reference (default: that of --model)')
    parser.add_argument('--block', type=int, default=4,
                        help='windows per bootstrap block (0: whole sequences)')
    parser.add_argument('--draws', type=int, default=2000)
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args()
    # not parse_names(args.models): it drops a repeated name, and a model may be compared
    # with itself or, with --reference-model, with another folder of the same kind
    names = [name.strip() for name in args.models.split(',') if name.strip()]
    if len(names) != 2 or args.block < 0 or args.draws < 1:
        parser.error('--models needs exactly two names; --block must be >= 0 and --draws >= 1')
    try:
        for name in names:
            parse_names(name)  # validates it
        folders = (args.model, args.reference_model or args.model)
        predictors = [build_predictor(name, model_dir=folder)
                      for name, folder in zip(names, folders, strict=True)]
        for path in args.data:
            report(path, names, predictors, args)
    except (UavPredictError, UavSynthError) as exc:
        parser.exit(2, f'error: {exc}\n')


def report(path: str, names: list[str], predictors: list[Predictor],
           args: argparse.Namespace) -> None:
    """Print the ratios and intervals of one data set."""
    tracks, description = load_tracks(path)
    windows = cut_windows(tracks)
    if len(windows) == 0:
        print(f'{description}: no windows (every track is shorter than 20 frames)')
        return
    points = [predict_windows(p, windows.observed_px, frames=windows.frames()).point_px()
              for p in predictors]
    print(f'{description}: {names[0]} / {names[1]}')
    for subset, mask in (('all', np.ones(len(windows), bool)), ('clean', windows.clean)):
        index = np.flatnonzero(mask)
        if index.size == 0:
            continue
        blocks = blocks_of(windows, index, args.block)
        rng = np.random.default_rng(args.seed)
        for h in HORIZONS:
            errors = [np.linalg.norm(p[:, h - 1] - windows.future_px[:, h - 1], axis=1)
                      for p in points]
            ratio = errors[0][index].mean() / errors[1][index].mean()
            draws = bootstrap_ratio(errors[0], errors[1], blocks, args.draws, rng)
            low, high = np.percentile(draws, [2.5, 97.5])
            print(f'  {subset:5s} @{h:2d}: ratio {ratio:.3f}  95% CI {low:.3f}-{high:.3f}  '
                  f'P(ratio < 1) {np.mean(draws < 1.0):.2f}  ({index.size} windows, '
                  f'{len(blocks)} blocks)')


if __name__ == '__main__':
    main()
