"""FDE ratio of two models with a block-bootstrap confidence interval: is a difference real?

Usage: uav-predict ratio-ci DATA [DATA ...] [--model MODEL_DIR] [--models rnn_mdn,kalman_cv]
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

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uav_predict.data.windows import HORIZONS, Windows, cut_windows
from uav_predict.errors import UavPredictError
from uav_predict.evaluation import load_tracks, predict_windows
from uav_predict.predictors.base import Predictor
from uav_predict.predictors.registry import build_predictor, parse_names

MAX_DRAWS = 100_000
"""Most bootstrap draws: fifty times the default, whose interval ends already move by well
under their distance; more only cost time (one resampling each, per subset and horizon)."""


@dataclass(frozen=True)
class BootstrapConfig:
    """How the windows are resampled.

    Attributes:
        block: Consecutive windows of one sequence per block; 0: one block per sequence.
        draws: Bootstrap draws per subset and horizon (1 to :data:`MAX_DRAWS`).
        seed: Seed of the resampling (the same draws at every horizon).
    """

    block: int = 4
    draws: int = 2000
    seed: int = 0

    def __post_init__(self) -> None:
        if self.block < 0 or not 1 <= self.draws <= MAX_DRAWS:
            msg = (f'--block must be >= 0 and --draws from 1 to {MAX_DRAWS}, got {self.block} '
                   f'and {self.draws}')
            raise UavPredictError(msg)


def build_pair(models: str, model_dir: str | Path | None = None,
               reference_model_dir: str | Path | None = None) -> tuple[list[str], list[Predictor]]:
    """The two predictors ``models`` (``'compared,reference'``) names, and their names.

    ``reference_model_dir`` defaults to ``model_dir``; ``None`` is the shipped model.

    Raises:
        UavPredictError: Unless ``models`` names exactly two known predictors.
        CheckpointError: For a bad model folder.
    """
    # not parse_names(models): it drops a repeated name, and a model may be compared
    # with itself or, with a reference folder, with another folder of the same kind
    names = [name.strip() for name in models.split(',') if name.strip()]
    if len(names) != 2:
        msg = f'--models needs exactly two names (compared,reference), got {models!r}'
        raise UavPredictError(msg)
    for name in names:
        parse_names(name)  # validates it
    folders = (model_dir, reference_model_dir or model_dir)
    return names, [build_predictor(name, model_dir=folder)
                   for name, folder in zip(names, folders, strict=True)]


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


def ratio_report(path: str | Path, names: Sequence[str], predictors: Sequence[Predictor],
                 config: BootstrapConfig) -> list[str]:
    """The ratios and intervals of one data set, as printed lines (see the module docstring).

    Raises:
        AnnotationError / DatasetFormatError: For missing or malformed data.
    """
    tracks, description = load_tracks(path)
    windows = cut_windows(tracks)
    if len(windows) == 0:
        return [f'{description}: no windows (every track is shorter than 20 frames)']
    points = [predict_windows(p, windows.observed_px, frames=windows.frames()).point_px()
              for p in predictors]
    lines = [f'{description}: {names[0]} / {names[1]}']
    for subset, mask in (('all', np.ones(len(windows), bool)), ('clean', windows.clean)):
        index = np.flatnonzero(mask)
        if index.size == 0:
            continue
        blocks = blocks_of(windows, index, config.block)
        rng = np.random.default_rng(config.seed)
        for h in HORIZONS:
            errors = [np.linalg.norm(p[:, h - 1] - windows.future_px[:, h - 1], axis=1)
                      for p in points]
            ratio = errors[0][index].mean() / errors[1][index].mean()
            draws = bootstrap_ratio(errors[0], errors[1], blocks, config.draws, rng)
            low, high = np.percentile(draws, [2.5, 97.5])
            lines.append(f'  {subset:5s} @{h:2d}: ratio {ratio:.3f}  95% CI {low:.3f}-{high:.3f}'
                         f'  P(ratio < 1) {np.mean(draws < 1.0):.2f}  ({index.size} windows, '
                         f'{len(blocks)} blocks)')
    return lines
