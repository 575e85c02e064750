"""The best classical predictor per subset and horizon, and every other model's ratio to it.

Classical: the predictors that need no training (:data:`CLASSICAL_NAMES`: ``kalman_cv``, the
oracle ``kalman_cv_tuned``, ``linear``, ``linear_last2``, ``last_point``), whichever were
evaluated. Per subset and horizon the one with the lowest mean FDE is the bar; each other
model (``rnn_mdn``, ``rnn_mdn_raw``, ...) gets its mean FDE divided by the bar's (below 1: it
beats every classical predictor there). Written at the end of ``metrics.md``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from uav_predict.metrics import MetricRow
from uav_predict.predictors.kalman_tuned import ORACLE_NAME
from uav_predict.predictors.registry import CLASSIC

CLASSICAL_NAMES = ('kalman_cv', ORACLE_NAME, *(n for n in CLASSIC if n != 'kalman_cv'))
"""The predictors counted as classical, in the order ties are broken."""


@dataclass(frozen=True)
class Bar:
    """The best classical predictor of one subset and horizon.

    Attributes:
        subset: ``all`` or ``clean``.
        horizon: Frames.
        model: The classical predictor with the lowest mean FDE.
        fde_px: Its mean FDE.
        ratios: ``(model, FDE / fde_px)`` of every non-classical model evaluated.
    """

    subset: str
    horizon: int
    model: str
    fde_px: float
    ratios: tuple[tuple[str, float], ...]


def best_classical(rows: Sequence[MetricRow]) -> list[Bar]:
    """One :class:`Bar` per subset and horizon that has a classical row, in row order."""
    order = {name: i for i, name in enumerate(CLASSICAL_NAMES)}
    others = [m for m in dict.fromkeys(r.model for r in rows) if m not in order]
    cells = dict.fromkeys((r.subset, r.horizon) for r in rows)
    bars = []
    for subset, horizon in cells:
        here = {r.model: r for r in rows if (r.subset, r.horizon) == (subset, horizon)}
        classical = [r for name, r in here.items() if name in order]
        if not classical:
            continue
        best = min(classical, key=lambda r: (r.fde_mean, order[r.model]))
        ratios = tuple((m, here[m].fde_mean / best.fde_mean) for m in others
                       if m in here and best.fde_mean > 0)
        bars.append(Bar(subset, horizon, best.model, best.fde_mean, ratios))
    return bars


def best_classical_markdown(rows: Sequence[MetricRow]) -> list[str]:
    """The ``metrics.md`` section of :func:`best_classical` (no lines unless at least one
    classical predictor and one other model were evaluated, or two classical ones)."""
    models = list(dict.fromkeys(r.model for r in rows))
    classical = [m for m in models if m in CLASSICAL_NAMES]
    if not classical or len(models) < 2:
        return []
    counts = {r.subset: r.windows for r in rows}
    same = 'clean' in counts and counts.get('all') == counts['clean']
    bars = [b for b in best_classical(rows) if not (same and b.subset == 'clean')]
    others = [m for m in models if m not in CLASSICAL_NAMES]
    lines = ['## Best classical predictor', '',
             f'Per subset and horizon, the lowest mean FDE of the classical predictors '
             f'evaluated ({", ".join(classical)}), and each other model\'s mean FDE divided '
             'by it (below 1: better than every classical predictor).']
    if ORACLE_NAME in classical:
        lines[-1] += (f' `{ORACLE_NAME}` is an oracle: its process noise was chosen in '
                      'hindsight on these windows (see the notes at the top).')
    header = ['subset', 'horizon', 'best classical', 'FDE/px', *(f'{m} / best' for m in others)]
    lines += ['', '| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    for bar in bars:
        name = f'{bar.model} (oracle)' if bar.model == ORACLE_NAME else bar.model
        ratios = dict(bar.ratios)
        cells = [bar.subset, str(bar.horizon), name, f'{bar.fde_px:.3f}',
                 *(f'{ratios[m]:.3f}' if m in ratios else '' for m in others)]
        lines.append('| ' + ' | '.join(cells) + ' |')
    lines.append('')
    return lines
