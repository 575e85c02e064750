"""The robustness table: the default model against the Kalman filter on every label style.

Builds (once, into ``--work``) the evaluation sets and scores each with ``uav-predict
evaluate`` (self-scored ``rnn_mdn``, the raw model ``rnn_mdn_raw`` and ``kalman_cv``):

* the EuRoC MAV flights of ``../shared/data/flights_3d`` projected through virtual static
  cameras (``uav-synth project-flights``), EO and IR presets, in every label style and in
  the compositions of :data:`COMPOSED`;
* synthetic stress sets (``uav-synth generate`` then ``uav-synth label-dataset``) with
  repeated labels and with slow, sub-pixel motion;
* Anti-UAV410 val and the EO sample (``../shared/data``).

Prints a markdown table: FDE ratio to the filter at 8/10/12 frames on all and on clean
windows, and the 2σ HDR coverage at 12 frames, for the self-scored and the raw model. All
sets are for evaluation only: nothing here trains on them.

    .venv/bin/python scripts/robustness.py [--work out/robustness] [--data ../shared/data]
        [--model DIR] [--sets "EO sample,val"] [--raw MODEL [MODEL ...]] [--summary CSV]

``--summary`` also writes the table as CSV (one row per set, subset and horizon), the input of
``scripts/readme_figures.py``. ``--misses 0.1 0.2 0.2:3 ...`` scores every set with those
missed detections too (``uav-predict evaluate --misses``) and prints, per set and setting, the
ratios, their change from the run without misses, the 2σ HDR coverage and the model's share
(``--summary`` then writes those rows).
"""

from __future__ import annotations

import argparse
import csv
import subprocess
import sys
from pathlib import Path
from typing import Any

from uav_common.label_styles import STYLES

ROOT = Path(__file__).resolve().parents[1]
HORIZONS = (8, 10, 12)
#: Label styles combined, as real labels of slow, far targets are (held and detector noise).
COMPOSED = ('slow+held', 'slow+detected+held')


def run(*argv: str) -> None:
    result = subprocess.run([sys.executable, '-m', *argv], cwd=ROOT, capture_output=True,
                            text=True, check=False)
    if result.returncode != 0:
        raise SystemExit(f'{" ".join(argv[:2])} failed:\n{result.stderr[-2000:]}')


def build_sets(work: Path, data: Path, cameras: int) -> dict[str, Path]:
    sets: dict[str, Path] = {}
    flights = data / 'flights_3d' / 'euroc_mav'
    if flights.is_dir():
        for sensor in ('eo', 'ir'):
            for style in (*STYLES, *COMPOSED):
                out = work / f'euroc_{sensor}_{style}'
                if not out.exists():
                    run('uav_synth.cli', 'project-flights', str(flights), '--out', str(out),
                        '--style', style, '--sensor', sensor, '--cameras', str(cameras),
                        '--seed', '0')
                sets[f'EuRoC {sensor.upper()}, {style}'] = out
    synthetic = work / 'synthetic_ir'
    if not synthetic.exists():
        config = work / 'synth_ir.yaml'
        config.write_text('camera:\n  sensor: anti_uav_ir\ntrajectory:\n  continuous: true\n'
                          '  fps: [20.0, 60.0]\n', encoding='utf-8')
        run('uav_synth.cli', 'generate', '--count', '300', '--seed', '11', '--out',
            str(synthetic), '--config', str(config), '--no-progress')
    for style in ('held', 'slow'):
        out = work / f'stress_{style}'
        if not out.exists():
            run('uav_synth.cli', 'label-dataset', str(synthetic), '--out', str(out), '--style',
                style, '--seed', '0', '--sensor', 'ir')
        sets[f'synthetic stress, {style}'] = out
    if (data / 'anti_uav410' / 'val').is_dir():
        sets['Anti-UAV410 val'] = data / 'anti_uav410' / 'val'
    sample = data / 'anti_uav_rgbt_sample' / '20190925_213001_1_2' / 'RGB_label.json'
    if sample.is_file():
        sets['EO sample'] = sample
    return sets


def score(name: str, annotations: Path, work: Path, model: Path | None = None,
          misses: str | None = None, models: str = 'rnn_mdn,rnn_mdn_raw,kalman_cv'
          ) -> dict[tuple[str, str, int], dict]:
    tag = '' if misses is None else '_misses_' + misses.replace(':', '_').replace('.', '')
    out = work / 'eval' / (name.replace(' ', '_').replace(',', '') + tag)
    extra = ['--model', str(model)] if model is not None else []
    extra += ['--misses', misses] if misses is not None else []
    run('uav_predict.cli', 'evaluate', '--annotations', str(annotations), '--out', str(out),
        '--models', models, '--examples', '0', '--no-progress', '--overwrite', *extra)
    with (out / 'metrics.csv').open(encoding='utf-8') as handle:
        return {(r['model'], r['subset'], int(r['horizon'])): r for r in csv.DictReader(handle)}


def ratio(rows: dict, model: str, subset: str, horizon: int) -> float:
    """FDE of ``model`` over the Kalman filter's, on ``subset`` at ``horizon``."""
    return (float(rows[(model, subset, horizon)]['fde_mean'])
            / float(rows[('kalman_cv', subset, horizon)]['fde_mean']))


def ratios(rows: dict, model: str, subset: str) -> str:
    return '/'.join(f'{ratio(rows, model, subset, h):.3f}' for h in HORIZONS)


def _errors(predictor: Any, observed_px: Any, truth: Any, steps: list[int]) -> Any:
    """``[W, H]`` point-forecast errors, px, at the horizons' steps."""
    import numpy as np

    from uav_predict.evaluation import predict_windows

    forecast = predict_windows(predictor, observed_px).point_px()[:, steps]
    return np.linalg.norm(forecast - truth, axis=-1)


def raw_table(sets: dict[str, Path], models: list[Path]) -> None:
    """The raw models' FDE ratios to the filter (all | clean windows) on every set, batched:
    minutes instead of the self-scored replay's hour, for comparing trained models."""
    import numpy as np

    from uav_predict.data.windows import cut_windows
    from uav_predict.evaluation import load_tracks
    from uav_predict.predictors.kalman import KalmanConfig, KalmanCV
    from uav_predict.predictors.rnn_mdn import load_predictor

    steps = [h - 1 for h in HORIZONS]
    predictors = [load_predictor(m) for m in models]
    kalman = KalmanCV(KalmanConfig(horizon=12))
    print('| set | ' + ' | '.join(f'{m} all | clean' for m in models) + ' |')
    print('|---|' + '---|---|' * len(models))
    for name, path in sets.items():
        tracks, _ = load_tracks(path)
        windows = cut_windows(tracks)
        truth = windows.future_px[:, steps]

        reference = _errors(kalman, windows.observed_px, truth, steps)
        cells = []
        for predictor in predictors:
            error = _errors(predictor, windows.observed_px, truth, steps)
            for mask in (np.ones(len(windows), dtype=bool), windows.clean):
                ratio = error[mask].mean(axis=0) / reference[mask].mean(axis=0)
                cells.append('/'.join(f'{r:.3f}' for r in ratio))
        print(f'| {name} ({len(windows)}) | ' + ' | '.join(cells) + ' |', flush=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--work', type=Path, default=ROOT / 'out' / 'robustness')
    parser.add_argument('--data', type=Path, default=ROOT.parent / 'shared' / 'data')
    parser.add_argument('--cameras', type=int, default=2, help='virtual cameras per flight')
    parser.add_argument('--model', type=Path, default=None,
                        help='model folder (default: the committed default model)')
    parser.add_argument('--sets', default='',
                        help='comma-separated substrings: only the sets whose name holds one')
    parser.add_argument('--raw', type=Path, nargs='+', default=None, metavar='MODEL',
                        help="only the raw models' ratios (no self-scoring), for these models")
    parser.add_argument('--summary', type=Path, default=None, metavar='CSV',
                        help='also write the table as CSV (docs/figures/robustness.csv)')
    parser.add_argument('--misses', nargs='+', default=None, metavar='RATE[:MEAN_BURST]',
                        help='score every set with these missed detections too')
    args = parser.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    sets = build_sets(args.work.resolve(), args.data.resolve(), args.cameras)
    wanted = [w.strip() for w in args.sets.split(',') if w.strip()]
    if wanted:
        sets = {n: p for n, p in sets.items() if any(w in n for w in wanted)}
    if args.raw:
        raw_table(sets, args.raw)
        return 0
    if args.misses:
        rows = misses_table(sets, args.work.resolve(), args.model, args.misses)
        if args.summary is not None:
            write_summary(args.summary, rows, MISSES_COLUMNS)
        return 0
    print('| set | windows (clean) | self-scored all | clean | raw model all | clean '
          '| 2σ HDR @12 self-scored all / clean | raw all / clean |')
    print('|---|---|---|---|---|---|---|---|')
    summary: list[dict[str, Any]] = []
    for name, path in sets.items():
        rows = score(name, path, args.work.resolve(), args.model)
        summary += summary_rows(name, rows)
        windows = rows[('kalman_cv', 'all', 12)]['windows']
        clean = rows[('kalman_cv', 'clean', 12)]['windows']

        def hdr(model: str, rows: dict = rows) -> str:
            return '/'.join(f"{float(rows[(model, s, 12)]['hdr_coverage_2sigma']):.2f}"
                            for s in ('all', 'clean'))

        print(f'| {name} | {windows} ({clean}) | {ratios(rows, "rnn_mdn", "all")} '
              f'| {ratios(rows, "rnn_mdn", "clean")} | {ratios(rows, "rnn_mdn_raw", "all")} '
              f'| {ratios(rows, "rnn_mdn_raw", "clean")} | {hdr("rnn_mdn")} '
              f'| {hdr("rnn_mdn_raw")} |', flush=True)
    if args.summary is not None:
        write_summary(args.summary, summary)
    return 0


SUMMARY_COLUMNS = ('set', 'subset', 'horizon', 'windows', 'ratio_self_scored', 'ratio_raw',
                   'hdr_2sigma_self_scored', 'hdr_2sigma_raw')


def summary_rows(name: str, rows: dict) -> list[dict[str, Any]]:
    """The CSV rows of one set: FDE ratios to the filter and 2σ HDR coverage."""
    out = []
    for subset in ('all', 'clean'):
        for h in HORIZONS:
            out.append({
                'set': name, 'subset': subset, 'horizon': h,
                'windows': rows[('kalman_cv', subset, h)]['windows'],
                'ratio_self_scored': f"{ratio(rows, 'rnn_mdn', subset, h):.4f}",
                'ratio_raw': f"{ratio(rows, 'rnn_mdn_raw', subset, h):.4f}",
                'hdr_2sigma_self_scored': rows[('rnn_mdn', subset, h)]['hdr_coverage_2sigma'],
                'hdr_2sigma_raw': rows[('rnn_mdn_raw', subset, h)]['hdr_coverage_2sigma']})
    return out


def write_summary(path: Path, rows: list[dict[str, Any]],
                  columns: tuple[str, ...] = SUMMARY_COLUMNS) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open('w', newline='', encoding='utf-8') as handle:
        writer = csv.DictWriter(handle, fieldnames=columns, lineterminator='\n')
        writer.writeheader()
        writer.writerows(rows)


MISSES_COLUMNS = ('set', 'misses', 'subset', 'horizon', 'windows', 'ratio', 'change',
                  'hdr_2sigma', 'model_share')


def misses_table(sets: dict[str, Path], work: Path, model: Path | None,
                 specs: list[str]) -> list[dict[str, Any]]:
    """Print, per set and miss setting, ``rnn_mdn``'s ratios to the coasting filter, their
    change from no misses, 2σ HDR at 12 and the model's share; return them as CSV rows."""
    print('| set | misses | all 8/10/12 (change) | clean 8/10/12 (change) '
          '| 2σ HDR @12 all / clean | model share |')
    print('|---|---|---|---|---|---|')
    out: list[dict[str, Any]] = []
    for name, path in sets.items():
        base = score(name, path, work, model, None, 'rnn_mdn,kalman_cv')
        for spec in ['0', *specs]:
            rows = base if spec == '0' else score(name, path, work, model, spec,
                                                  'rnn_mdn,kalman_cv')
            cells = []
            for subset in ('all', 'clean'):
                now = [ratio(rows, 'rnn_mdn', subset, h) for h in HORIZONS]
                was = [ratio(base, 'rnn_mdn', subset, h) for h in HORIZONS]
                change = max(n - w for n, w in zip(now, was, strict=True))
                cells.append('/'.join(f'{r:.3f}' for r in now) + f' ({change:+.3f})')
                for h, n, w in zip(HORIZONS, now, was, strict=True):
                    out.append({'set': name, 'misses': spec, 'subset': subset, 'horizon': h,
                                'windows': rows[('kalman_cv', subset, h)]['windows'],
                                'ratio': f'{n:.4f}', 'change': f'{n - w:+.4f}',
                                'hdr_2sigma': rows[('rnn_mdn', subset, h)]['hdr_coverage_2sigma'],
                                'model_share': rows[('rnn_mdn', subset, h)]['model_share']})
            hdr = '/'.join(f"{float(rows[('rnn_mdn', s, 12)]['hdr_coverage_2sigma']):.2f}"
                           for s in ('all', 'clean'))
            share = float(rows[('rnn_mdn', 'all', 12)]['model_share'])
            print(f'| {name} | {spec} | {cells[0]} | {cells[1]} | {hdr} | {share:.3f} |',
                  flush=True)
    return out


if __name__ == '__main__':
    sys.exit(main())
