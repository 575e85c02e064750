"""Print FDE ratios (model / reference) at each horizon from one or more metrics.csv files.

Usage: python scripts/ratios.py OUT_DIR [OUT_DIR ...] [--model rnn_mdn] [--reference kalman_cv]
Prints, per file and subset: the ratio at 8/10/12 frames, the model's 2-sigma coverage and NLL
at 12, and the window count. Below 1 means the model beats the reference.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('dirs', nargs='+', type=Path)
    parser.add_argument('--model', default='rnn_mdn')
    parser.add_argument('--reference', default='kalman_cv')
    args = parser.parse_args()
    for folder in args.dirs:
        path = folder / 'metrics.csv' if folder.is_dir() else folder
        with path.open(encoding='utf-8') as handle:
            rows = list(csv.DictReader(handle))
        table = {(r['model'], r['subset'], int(r['horizon'])): r for r in rows}
        for subset in ('all', 'clean'):
            try:
                ratios = [float(table[args.model, subset, h]['fde_mean'])
                          / float(table[args.reference, subset, h]['fde_mean'])
                          for h in (8, 10, 12)]
            except KeyError:
                continue
            m12 = table[args.model, subset, 12]
            r12 = table[args.reference, subset, 12]
            print(f'{path.parent.name:28s} {subset:5s} ratio {ratios[0]:.3f}/{ratios[1]:.3f}/'
                  f'{ratios[2]:.3f}  fde12 {float(m12["fde_mean"]):7.2f} vs '
                  f'{float(r12["fde_mean"]):7.2f}  med12 {float(m12["fde_median"]):6.2f} vs '
                  f'{float(r12["fde_median"]):6.2f}  cov2 {float(m12["coverage_2sigma"]):.3f} '
                  f'(ref {float(r12["coverage_2sigma"]):.3f})  hdr2 '
                  f'{float(m12.get("hdr_coverage_2sigma") or "nan"):.3f}  nll12 '
                  f'{float(m12["nll_mean"]):6.2f} vs {float(r12["nll_mean"]):6.2f}  '
                  f'n={m12["windows"]}')


if __name__ == '__main__':
    main()
