"""FDE ratios (model / reference) at each horizon from the metrics.csv of evaluation runs.

Usage: uav-predict ratios OUT_DIR [OUT_DIR ...] [--model rnn_mdn] [--reference kalman_cv]

Each OUT_DIR is a ``uav-predict evaluate --out`` folder (or its ``metrics.csv``). Printed, per
file and subset: the ratio at 8/10/12 frames, the 12-frame FDE mean and median of both, the
model's 2-sigma (and HDR) coverage and both NLLs at 12, and the window count. Below 1 means
the model beats the reference. A subset without both models is left out.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from pathlib import Path

from uav_common.files import read_text_file
from uav_predict.errors import UavPredictError

METRICS_NAME = 'metrics.csv'  # uav_predict.evaluation.METRICS_FILE (not imported: torch)
HORIZONS = (8, 10, 12)
SUBSETS = ('all', 'clean')


def read_metrics(path: str | Path) -> tuple[Path, dict[tuple[str, str, int], dict[str, str]]]:
    """The rows of one metrics file by ``(model, subset, horizon)``, and the file's path.

    ``path`` is the file or the folder holding it.

    Raises:
        UavPredictError: If the file cannot be read or lacks the model, subset or horizon
            column.
    """
    path = Path(path)
    if path.is_dir():
        path = path / METRICS_NAME
    text = read_text_file(path, what='metrics file', error=UavPredictError)
    try:
        return path, {(r['model'], r['subset'], int(r['horizon'])): r
                      for r in csv.DictReader(io.StringIO(text))}
    except (KeyError, ValueError, TypeError) as exc:
        msg = f'{path} is not a metrics file of uav-predict evaluate ({exc!r} in a row)'
        raise UavPredictError(msg) from exc


def ratio_table(paths: Sequence[str | Path], *, model: str = 'rnn_mdn',
                reference: str = 'kalman_cv') -> list[str]:
    """The printed table: a header line, then one line per file and subset.

    Raises:
        UavPredictError: For an unreadable or malformed metrics file.
    """
    lines = [f'{model} / {reference}: FDE ratio at 8/10/12 frames; at 12: FDE mean and median, '
             f'2-sigma coverage (reference), HDR coverage, NLL']
    for source in paths:
        path, table = read_metrics(source)
        for subset in SUBSETS:
            try:
                ratios = [float(table[model, subset, h]['fde_mean'])
                          / float(table[reference, subset, h]['fde_mean']) for h in HORIZONS]
                m12, r12 = table[model, subset, 12], table[reference, subset, 12]
                lines.append(
                    f'{path.parent.name:28s} {subset:5s} ratio {ratios[0]:.3f}/{ratios[1]:.3f}/'
                    f'{ratios[2]:.3f}  fde12 {float(m12["fde_mean"]):7.2f} vs '
                    f'{float(r12["fde_mean"]):7.2f}  med12 {float(m12["fde_median"]):6.2f} vs '
                    f'{float(r12["fde_median"]):6.2f}  cov2 {float(m12["coverage_2sigma"]):.3f} '
                    f'(ref {float(r12["coverage_2sigma"]):.3f})  hdr2 '
                    f'{float(m12.get("hdr_coverage_2sigma") or "nan"):.3f}  nll12 '
                    f'{float(m12["nll_mean"]):6.2f} vs {float(r12["nll_mean"]):6.2f}  '
                    f'n={m12["windows"]}')
            except KeyError as exc:
                if isinstance(exc.args[0], tuple):  # this subset lacks a model: left out
                    continue
                msg = f'{path} has no column {exc.args[0]!r}'
                raise UavPredictError(msg) from exc
            except (ValueError, TypeError) as exc:
                msg = f'{path}: a {subset} row of {model} or {reference} is not numeric ({exc})'
                raise UavPredictError(msg) from exc
    return lines
