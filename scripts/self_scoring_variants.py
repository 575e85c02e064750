"""Self-scoring settings side by side: the default model's self-scored forecast under several
:class:`~uav_predict.self_scoring.config.SelfScoringConfig` variants, on annotation sets.

The model's and the filter's own forecasts do not depend on the scoring, so each track's are
computed once and shared by the variants. Prints, per set and variant, the FDE ratio to the
Kalman filter at 8/10/12 frames on all and on clean windows, and the 2σ and 1σ HDR coverage
(``--hdr-samples`` draws per window; ``uav-predict evaluate`` uses 400) and the NLL at 12, on
all / clean windows, then the FDE ratio to the best of ``kalman_cv``, ``linear`` and
``last_point`` (per subset and horizon). ``--misses RATE[:MEAN_BURST]`` hides detections as
``uav-predict evaluate --misses`` does (the baselines coast on the same misses). For
evaluation only: nothing here trains on the sets.

    .venv/bin/python scripts/self_scoring_variants.py \\
        '{"default": {}, "sharp point": {"point_sharpness": 1.0}}' SET [SET ...]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from uav_common.errors import UavTrajError
from uav_predict.commands.miss_options import add_miss_arguments, misses_from
from uav_predict.data.misses import Misses
from uav_predict.data.windows import cut_windows
from uav_predict.evaluation import load_tracks, online_windows
from uav_predict.metrics import score_predictions
from uav_predict.predictors.registry import build_predictor
from uav_predict.self_scoring.config import SelfScoringConfig
from uav_predict.self_scoring.offline import self_scored_windows

HORIZONS = (8, 10, 12)


class Remembered:
    """A predictor whose forecasts of a batch are computed once (keyed by its bytes)."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.cache: dict[str, Any] = {}
        for name in ('min_observations', 'horizon', 'name', 'component_expert', 'reads_gaps',
                     'expert_names'):
            if hasattr(inner, name):
                setattr(self, name, getattr(inner, name))

    def predict(self, batch: np.ndarray, *frames: Any) -> Any:
        key = hashlib.sha1(np.ascontiguousarray(batch).tobytes()).hexdigest()
        if key not in self.cache:
            self.cache[key] = self.inner.predict(batch, *frames)
        return self.cache[key]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('variants', help='JSON object: name -> SelfScoringConfig fields')
    parser.add_argument('sets', nargs='+', type=Path, help='annotation files or folders')
    parser.add_argument('--model', type=Path, default=None,
                        help='model folder (default: the committed default model)')
    parser.add_argument('--hdr-samples', type=int, default=256)
    add_miss_arguments(parser, 'every predictor sees them, the filters coast')
    args = parser.parse_args()
    try:
        variants = {name: SelfScoringConfig(**{k: tuple(v) if isinstance(v, list) else v
                                               for k, v in fields.items()})
                    for name, fields in json.loads(args.variants).items()}
    except (ValueError, TypeError) as exc:
        parser.error(f'variants: {exc}')
    try:
        score_sets(variants, args.sets, args.model, args.hdr_samples, misses_from(args))
    except UavTrajError as exc:  # a missing or malformed set or model: one line
        print(f'self_scoring_variants.py: error: {exc}', file=sys.stderr)
        return 2
    return 0


def score_sets(variants: dict[str, SelfScoringConfig], sets: list[Path], model_dir: Path | None,
               hdr_samples: int, misses: Misses | None = None) -> None:
    """Print one table row per set and variant (module docstring)."""
    model = Remembered(build_predictor('rnn_mdn_raw', model_dir=model_dir))
    kalman = Remembered(build_predictor('kalman_cv', horizon=model.horizon))
    for path in sets:
        tracks, _ = load_tracks(path)
        windows = cut_windows(tracks)
        inputs = (windows.observed_px if misses is None  # what the coasting tracker reads
                  else online_windows(tracks, windows.sequence,
                                      windows.start_frame + windows.observed_px.shape[1] - 1,
                                      misses, model.min_observations).observed_px)
        filtered = kalman.inner.predict(inputs)
        base = {(r.subset, r.horizon): r.fde_mean
                for r in score_predictions('kalman_cv', filtered, windows.future_px,
                                           windows.clean, HORIZONS, hdr_samples=10)}
        best = dict(base)
        for other in ('linear', 'last_point'):
            made = build_predictor(other, horizon=model.horizon).predict(inputs)
            for r in score_predictions(other, made, windows.future_px, windows.clean,
                                       HORIZONS, hdr_samples=10):
                best[(r.subset, r.horizon)] = min(best[(r.subset, r.horizon)], r.fde_mean)
        for name, config in variants.items():
            made = self_scored_windows(tracks, windows, model, kalman, config=config,
                                       misses=misses)
            rows = {(r.subset, r.horizon): r
                    for r in score_predictions(name, made, windows.future_px, windows.clean,
                                               HORIZONS, hdr_samples=hdr_samples)}
            ratios = ' | '.join('/'.join(f'{rows[(s, h)].fde_mean / base[(s, h)]:.3f}'
                                         for h in HORIZONS) for s in ('all', 'clean'))
            cover = '/'.join(f'{rows[(s, 12)].hdr_coverage_2sigma:.3f}' for s in ('all', 'clean'))
            inner = '/'.join(f'{rows[(s, 12)].hdr_coverage_1sigma:.3f}' for s in ('all', 'clean'))
            nll = '/'.join(f'{rows[(s, 12)].nll_mean:.2f}' for s in ('all', 'clean'))
            to_best = ' | '.join('/'.join(f'{rows[(s, h)].fde_mean / best[(s, h)]:.3f}'
                                          for h in HORIZONS) for s in ('all', 'clean'))
            print(f'| {path.name} | {name} | {ratios} | {cover} | {inner} | {nll} | {to_best} |',
                  flush=True)
        model.cache.clear()
        kalman.cache.clear()


if __name__ == '__main__':
    sys.exit(main())
