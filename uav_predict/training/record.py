"""The files of a training run's MODEL_DIR and how they are written: the names, the
``config.yaml`` record (with machine paths made portable), ``history.csv``, the training
curve, the publication of the best model, and the removal of a killed run's temporaries.
"""

from __future__ import annotations

import csv
import io
import logging
import os
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import torch
import yaml

from uav_common.configuration import to_mapping
from uav_common.files import atomic_path, atomic_write_text
from uav_predict.checkpoint import read_checkpoint
from uav_predict.predictors.rnn_mdn import MODEL_FILE, PARTIAL_MODEL_FILE
from uav_predict.training.config import RunConfig

LOG = logging.getLogger(__name__)

BEST_FILE = MODEL_FILE
PARTIAL_BEST_FILE = PARTIAL_MODEL_FILE
LAST_FILE = 'last.pt'
CONFIG_FILE = 'config.yaml'
HISTORY_FILE = 'history.csv'
CURVE_FILE = 'training_curve.png'
HISTORY_FIELDS = ('epoch', 'train_nll', 'val_nll', 'val_fde_px', 'learning_rate',
                  'windows_per_s')
# Every file a run writes into MODEL_DIR (their stale temporary files are removed on start).
RUN_FILES = (BEST_FILE, PARTIAL_BEST_FILE, LAST_FILE, CONFIG_FILE, HISTORY_FILE, CURVE_FILE)


def member_name(seed: int) -> str:
    """The folder of an ensemble's member trained with ``seed``."""
    return f'seed{seed}'


def write_history(out_dir: Path, history: list[dict[str, float]]) -> None:
    """``out_dir/history.csv``: one row per epoch, the columns ``HISTORY_FIELDS``."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=HISTORY_FIELDS, lineterminator='\n')
    writer.writeheader()
    for row in history:
        writer.writerow({k: row[k] for k in HISTORY_FIELDS})
    atomic_write_text(out_dir / HISTORY_FILE, buffer.getvalue())


def plot_training_curve(history: list[dict[str, float]], path: Path, best_epoch: int,
                        baselines: dict[str, float] | None = None) -> None:
    """Train and validation NLL per epoch (left) and validation FDE in pixels (right).

    ``baselines``: FDE of simple predictors on the same validation windows, drawn as
    horizontal lines so the curve can be judged at a glance.
    """
    import matplotlib

    matplotlib.use('Agg')
    from matplotlib import pyplot
    from matplotlib.ticker import MaxNLocator

    epochs = [row['epoch'] for row in history]
    figure, (left, right) = pyplot.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    left.plot(epochs, [row['train_nll'] for row in history], marker='.', label='train')
    left.plot(epochs, [row['val_nll'] for row in history], marker='.', label='validation')
    left.axvline(best_epoch, color='grey', linestyle=':', label=f'best (epoch {best_epoch})')
    left.set_xlabel('epoch')
    left.set_ylabel('NLL per point (scaled frame)')
    left.legend()
    left.grid(alpha=0.3)
    right.plot(epochs, [row['val_fde_px'] for row in history], marker='.', color='C1',
               label='RNN-MDN')
    fde = [row['val_fde_px'] for row in history]
    for index, (name, value) in enumerate(sorted((baselines or {}).items())):
        right.axhline(value, color=f'C{index + 2}', linestyle='--',
                      label=f'{name} {value:.1f} px')
    # Keep the model's curve readable: far-off baselines stay in the legend only.
    top = max(max(fde), min((baselines or {'': max(fde)}).values()))
    right.set_ylim(0.0, 1.3 * top)
    right.legend()
    right.set_xlabel('epoch')
    right.set_ylabel('validation FDE at last step [px]')
    right.grid(alpha=0.3)
    for axis in (left, right):
        axis.xaxis.set_major_locator(MaxNLocator(integer=True))
    figure.suptitle('RNN-MDN training')
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format='png', dpi=100)
    pyplot.close(figure)


def portable_path(text: str) -> str:
    """A path as ``config.yaml`` records it, without the machine's folders: as given when
    relative, else relative to the working folder when inside it, else just its name."""
    path = Path(text)
    if not path.is_absolute() or not path.name:
        return text
    pairs: tuple[tuple[Path, Path], ...]
    try:
        cwd = Path.cwd()
        pairs = ((path, cwd), (path.resolve(), cwd.resolve()))
    except OSError:
        pairs = ()
    for candidate, base in pairs:
        try:
            return str(candidate.relative_to(base))
        except ValueError:
            continue
    return path.name


# An absolute path inside free text (a word starting with '/', also after '=' as in --x=/a/b).
_ABSOLUTE_WORD = re.compile(r"(?<![\w.\-/~:])/[^\s'\"]+")


def portable_text(text: str) -> str:
    """``text`` with every absolute path in it made portable (:func:`portable_path`)."""
    return _ABSOLUTE_WORD.sub(lambda m: portable_path(m.group()), text)


def config_document(config: RunConfig, *, data_path: str | None, command_line: str | None,
                     windows: dict[str, int], baselines: dict[str, float],
                     resumed: list[str]) -> str:
    """The ``config.yaml`` of a new run: its config, data, command and validation facts."""
    # No machine-specific absolute paths in the record (a committed config.yaml is read
    # anywhere): the data path and every absolute path of the command made portable.
    if command_line is not None:
        command_line = portable_text(command_line)
    document: dict[str, Any] = {
        **to_mapping(config),
        'seed': config.train.seed,
        'data': None if data_path is None else portable_path(data_path),
        'command': command_line,
        'resumed_by': resumed,
        'windows': windows,
        'validation_fde_px_baselines': baselines,
        'torch_version': str(torch.__version__),
    }
    return yaml.safe_dump(document, sort_keys=False)


def resumed_document(out_dir: Path, config: RunConfig, resumed: list[str]) -> str:
    """The existing config.yaml with the new epoch limit and the resume command appended."""
    try:
        document = yaml.safe_load((out_dir / CONFIG_FILE).read_text(encoding='utf-8')) or {}
    except (OSError, yaml.YAMLError):
        document = {}
    document['train'] = to_mapping(config.train)
    document['resumed_by'] = resumed
    return yaml.safe_dump(document, sort_keys=False)


def publish_best(out_dir: Path, best_epoch: int) -> None:
    """Rename the finished run's ``model.partial.pt`` onto ``model.pt`` (the last step).

    Without a ``model.partial.pt`` the run (a resume) found nothing better than the
    ``model.pt`` of the run it continued, which stays. One from an epoch other than
    ``best_epoch`` (possible only after a resume with fewer epochs than were already run) is
    not the best of the recorded history and is left unpublished, with a warning.
    """
    partial = out_dir / PARTIAL_BEST_FILE
    if not partial.exists():
        return
    epoch = read_checkpoint(partial).get('epoch')
    if epoch != best_epoch:
        LOG.warning('%s is from epoch %s, not the best epoch %d of the history: not renamed '
                    'to %s', partial, epoch, best_epoch, BEST_FILE)
        return
    os.replace(partial, out_dir / BEST_FILE)


def remove_stale_temporaries(folder: Path, names: Iterable[str]) -> list[Path]:
    """Remove the temporary files an interrupted run left in ``folder`` for ``names``.

    Only exact matches of the hidden names that :mod:`uav_common.files` gives the temporary
    file of ``folder/<name>`` are removed: ``.<name>.XXXXXXXX.tmp`` (``atomic_write_bytes``)
    and ``.<stem>.XXXXXXXX<suffix>`` (``atomic_path``), where ``XXXXXXXX`` are mkstemp's
    eight random characters. Call it only where no other process is writing these files.

    Returns:
        The removed files.
    """
    patterns = []
    for name in names:
        stem, suffix = os.path.splitext(name)
        patterns.append(re.escape(f'.{name}.') + '[a-z0-9_]{8}' + re.escape('.tmp'))
        patterns.append(re.escape(f'.{stem}.') + '[a-z0-9_]{8}' + re.escape(suffix or '.tmp'))
    matcher = re.compile('|'.join(f'(?:{p})' for p in patterns))
    removed = []
    if folder.is_dir():
        for path in folder.iterdir():
            if matcher.fullmatch(path.name) and path.is_file():
                try:
                    path.unlink()
                except OSError as exc:
                    LOG.warning('cannot remove stale temporary file %s: %s', path, exc)
                    continue
                removed.append(path)
    if removed:
        LOG.info('removed %d temporary file(s) of an interrupted run in %s: %s', len(removed),
                 folder, ', '.join(p.name for p in removed))
    return removed
