"""Prototype analysis and sim-to-real comparison of trajectory sets (``uav-predict diversity``).

For every input (a uav_synth dataset folder, or Anti-UAV annotation files / folders; real
annotations split into runs of present frames) the tracks are cut into sub-sequences of
``PrototypeConfig.length`` frames, aligned and quantised (:mod:`uav_predict.analysis.prototypes`)
and drawn in the paper's layout. With two or more inputs the first is the reference: shared
prototypes (fitted on the union, or on ``fit_on``), each input's shares side by side, and the
per-frame speed, acceleration, turning and track-length distributions with their
Jensen-Shannon divergence and Wasserstein distance
(:mod:`uav_predict.analysis.trajectory_stats`). ``augment`` (a training config) applies its
label artefacts to the synthetic inputs, so they are compared as the model sees them;
annotations are never changed.

Outputs in ``out``, each written atomically: ``diversity_<input>.png``, ``prototypes.csv``
and, with two or more inputs, ``comparison_prototypes.png``, ``comparison_<quantity>.png``,
``comparison.csv`` and ``comparison.md``. Details: docs/EVALUATION.md ("Diagnostics").
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.distance import jensenshannon
from tqdm import tqdm

from uav_common.files import atomic_write_text
from uav_common.output_checks import check_writable_folder
from uav_predict.analysis.prototypes import (
    Aligned,
    PrototypeConfig,
    Prototypes,
    SubSequences,
    align,
    cut_subsequences,
    fit_prototypes,
)
from uav_predict.analysis.trajectory_stats import (
    QUANTITIES,
    StatisticsConfig,
    compare_statistics,
    compute_statistics,
    split_present_runs,
)
from uav_predict.data.annotations import annotation_files, read_sequence
from uav_predict.data.augment import AugmentConfig, augment_windows
from uav_predict.data.synthetic import is_synthetic_dataset, load_synthetic_dataset
from uav_predict.errors import UavPredictError


@dataclass(frozen=True)
class TrackSet:
    """The tracks of one input.

    Attributes:
        name: Short name used in file names, tables and legends.
        kind: ``'synthetic'`` or ``'annotations'``.
        source: The path given on the command line.
        tracks: Each ``[T, 2]`` px, consecutive frames, no NaN.
        image_sizes_px: Distinct ``(width, height)`` of the source images.
        fps: Distinct frame rates (synthetic data only; annotations carry none).
    """

    name: str
    kind: str
    source: Path
    tracks: list[np.ndarray]
    image_sizes_px: tuple[tuple[int, int], ...]
    fps: tuple[float, ...]


def _load_synthetic(path: Path, name: str) -> TrackSet:
    tracks, sizes, rates = [], set(), set()
    for record in load_synthetic_dataset(path):
        tracks.append(np.asarray(record.track_uv, dtype=float))
        intrinsics = record.intrinsics
        sizes.add((int(intrinsics.width_px), int(intrinsics.height_px)))
        rates.add(float(record.fps))
    if not tracks:
        msg = f'synthetic dataset {path} holds no trajectory'
        raise UavPredictError(msg)
    return TrackSet(name, 'synthetic', path, tracks, tuple(sorted(sizes)), tuple(sorted(rates)))


def _load_annotations(path: Path, name: str) -> TrackSet:
    files = annotation_files(path)
    tracks: list[np.ndarray] = []
    sizes: set[tuple[int, int]] = set()
    for file in tqdm(files, desc=f'reading {name}', unit='file', leave=False,
                     disable=len(files) < 20):
        sequence = read_sequence(file)
        width, height = sequence.image_size_px
        sizes.add((int(width), int(height)))
        tracks.extend(split_present_runs(sequence.centers_px))
    if not tracks:
        msg = f'annotations under {path} have no frame with the target present'
        raise UavPredictError(msg)
    return TrackSet(name, 'annotations', path, tracks, tuple(sorted(sizes)), ())


def augment_tracks(tracks: Sequence[np.ndarray], config: AugmentConfig, chunk: int,
                   rng: np.random.Generator) -> list[np.ndarray]:
    """Tracks with training label artefacts, applied per ``chunk``-frame piece.

    Each track is cut into consecutive pieces of ``chunk`` frames (a shorter remainder is
    dropped; tracks shorter than one chunk are dropped), the pieces are augmented as training
    windows (observed part only, :func:`uav_predict.data.augment.augment_windows`) and put back
    together.
    """
    out = []
    for track in tracks:
        pieces = len(track) // chunk
        if pieces == 0:
            continue
        windows = np.asarray(track[: pieces * chunk], dtype=float).reshape(pieces, chunk, 2)
        augmented, _ = augment_windows(windows, windows[:, :0], rng, config)
        out.append(augmented.reshape(pieces * chunk, 2))
    return out


def load_track_set(path: str | Path, *, name: str | None = None) -> TrackSet:
    """Load one input: a uav_synth dataset folder, or annotation file(s) (autodetected).

    A folder with a ``manifest.json`` is a synthetic dataset; any other file or folder is read
    as Anti-UAV annotations (``*.txt`` / ``*.json``, ``att/`` skipped).

    Raises:
        UavPredictError: If ``path`` does not exist or holds no usable track.
        AnnotationError / DatasetFormatError: On a malformed file.
    """
    path = Path(path)
    if not path.exists():
        msg = f'input not found: {path}'
        raise UavPredictError(msg)
    name = name or _default_name(path)
    if is_synthetic_dataset(path):
        return _load_synthetic(path, name)
    return _load_annotations(path, name)


def _default_name(path: Path) -> str:
    stem = path.stem if path.is_file() else path.name
    return re.sub(r'[^A-Za-z0-9_.-]+', '_', stem) or 'input'


def _unique_names(names: Sequence[str]) -> list[str]:
    seen: dict[str, int] = {}
    result = []
    for name in names:
        count = seen.get(name, 0)
        seen[name] = count + 1
        result.append(name if count == 0 else f'{name}_{count + 1}')
    return result


def analyse(tracks: Sequence[np.ndarray],
            config: PrototypeConfig) -> tuple[SubSequences, Aligned]:
    """Cut and align the tracks of one input (no learning yet)."""
    subsequences = cut_subsequences(tracks, length=config.length, stride=config.stride)
    aligned = align(subsequences.points_px, scale=config.scale,
                    min_scale_px=config.min_scale_px)
    return subsequences, aligned


# ----------------------------------------------------------------------------- tables


def _csv_text(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator='\n')
    writer.writerow(header)
    writer.writerows(rows)
    return buffer.getvalue()


def _share_rows(fit: str, name: str, prototypes: Prototypes,
                assignment: np.ndarray) -> list[list[object]]:
    counts = np.bincount(assignment, minlength=prototypes.count)
    shares = prototypes.shares(assignment)
    return [[fit, name, j + 1, label, int(counts[j]), f'{shares[j]:.6f}']
            for j, label in enumerate(prototypes.labels())]


def _share_divergence_bits(a: np.ndarray, b: np.ndarray) -> float:
    if a.sum() == 0 or b.sum() == 0:
        return math.nan
    return float(jensenshannon(a, b, base=2.0)) ** 2


def _describe_rates(rates: Sequence[float]) -> str:
    """Frame rates for a report line: a short list, or the range of many."""
    if not rates:
        return 'not recorded'
    if len(rates) <= 4:
        return ', '.join(f'{r:g}' for r in rates)
    return f'{min(rates):.3g}-{max(rates):.3g} ({len(rates)} distinct)'


def _markdown(sets: Sequence[TrackSet], rows: Sequence[Sequence[object]], fit_on: str,
              shares: np.ndarray, labels: Sequence[str], config: PrototypeConfig) -> str:
    lines = ['# Synthetic vs real: trajectory statistics', '']
    lines.append('Inputs (the first is the reference):')
    lines.append('')
    for s in sets:
        sizes = ', '.join(f'{w}x{h}' for w, h in s.image_sizes_px) or 'unknown'
        rates = _describe_rates(s.fps)
        lengths = np.array([len(t) for t in s.tracks])
        lines.append(f'- **{s.name}** ({s.kind}, `{s.source}`): {len(s.tracks)} tracks, '
                     f'{int(lengths.sum())} frames, images {sizes} px, fps {rates}')
    lines += ['', 'All quantities are per frame (the annotations carry no frame rate); pixel '
              'quantities depend on the image size and focal length of each source. JS: '
              'Jensen-Shannon divergence of histograms on shared bins, base 2 (0 = identical, '
              '1 = disjoint). W: 1-D Wasserstein distance, in the unit of the quantity.', '']
    lines.append('| reference | other | quantity | unit | n ref | n other | median ref | '
                 'median other | JS / bit | W |')
    lines.append('|---|---|---|---|---:|---:|---:|---:|---:|---:|')
    for r in rows:
        lines.append('| ' + ' | '.join(str(c) for c in
                                       (r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[10],
                                        r[11])) + ' |')
    lines += ['', f'## Prototype shares (prototypes fitted on {fit_on}; {config.prototypes} '
              f'prototypes, {config.length}-frame sub-sequences, stride {config.stride}, scale '
              f'{config.scale})', '']
    lines.append('| prototype | label | ' + ' | '.join(s.name for s in sets) + ' |')
    lines.append('|---|---|' + '---:|' * len(sets))
    for j, label in enumerate(labels):
        cells = ' | '.join(f'{shares[i, j]:.1%}' for i in range(len(sets)))
        lines.append(f'| P{j + 1} | {label} | {cells} |')
    lines.append('')
    return '\n'.join(lines)


def _augmented(sets: list[TrackSet], augment: Path, config: PrototypeConfig,
               seed: int) -> list[TrackSet]:
    """``sets`` with the synthetic ones augmented as the training config ``augment`` says."""
    from uav_predict.training.config import load_run_config
    augment_config = load_run_config(augment).augment
    sets = [dataclasses.replace(s, tracks=augment_tracks(
                s.tracks, augment_config, config.length,
                np.random.default_rng([seed, 99, i])))
            if s.kind == 'synthetic' else s for i, s in enumerate(sets)]
    for s in sets:
        if not s.tracks:
            msg = f'{s.name}: no track of at least {config.length} frames to augment'
            raise UavPredictError(msg)
    return sets


def write_diversity(paths: Sequence[Path], out: Path, *, config: PrototypeConfig,
                    names: Sequence[str] | None = None, fit_on: str = 'union', seed: int = 0,
                    augment: Path | None = None) -> list[str]:
    """Analyse ``paths`` and write the figures and tables into ``out`` (see the module).

    Args:
        paths: The inputs; with two or more, the first is the reference.
        out: Output folder (created; checked before any input is read).
        config: Sub-sequence cut, alignment and prototype learning.
        names: Display name per input (default: the folder or file name).
        fit_on: ``'union'`` or the name of the input the shared prototypes are fitted on.
        seed: Seed of every random choice (prototype seeding, drawn subsets, augmentation).
        augment: A training config whose ``augment:`` section is applied to synthetic inputs.

    Returns:
        One summary line per input, then the output folder's line.

    Raises:
        UavPredictError: For a bad name or ``fit_on``, or too little data.
        OutputError: If ``out`` cannot be written.
    """
    from uav_predict.analysis import plots  # matplotlib only once figures are drawn

    check_writable_folder(out)  # before any data is loaded: a bad --out fails at once
    if names is not None and len(names) != len(paths):
        msg = f'{len(names)} --name given for {len(paths)} --data inputs'
        raise UavPredictError(msg)
    names = _unique_names(names or [_default_name(Path(p)) for p in paths])
    if fit_on != 'union' and fit_on not in names:
        msg = f'--fit-on {fit_on!r} is neither "union" nor an input name ({", ".join(names)})'
        raise UavPredictError(msg)
    sets = [load_track_set(p, name=n) for p, n in zip(paths, names, strict=True)]
    if augment is not None:
        sets = _augmented(sets, augment, config, seed)
    cut = [analyse(s.tracks, config) for s in sets]
    rows: list[list[object]] = []
    summary = []
    for i, (track_set, (_, aligned)) in enumerate(
            tqdm(list(zip(sets, cut, strict=True)), desc='prototypes', unit='input')):
        rng = np.random.default_rng([seed, i])
        if len(aligned) < config.prototypes:
            msg = (f'{track_set.name}: {len(aligned)} sub-sequences of {config.length} frames '
                   f'are too few for {config.prototypes} prototypes')
            raise UavPredictError(msg)
        prototypes = fit_prototypes(aligned, config, rng=rng)
        assignment = prototypes.assign(aligned)
        plots.plot_diversity(out / f'diversity_{track_set.name}.png', track_set, aligned,
                             prototypes, assignment, rng)
        rows += _share_rows('own', track_set.name, prototypes, assignment)
        summary.append(f'{track_set.name}: {len(track_set.tracks)} tracks, {len(aligned)} '
                       f'sub-sequences, quantisation error {prototypes.quantisation_error:.4g}')
    if len(sets) >= 2:
        rows += _compare(sets, [a for _, a in cut], config, StatisticsConfig(), fit_on, out,
                         np.random.default_rng([seed, len(sets)]))
    atomic_write_text(out / 'prototypes.csv', _csv_text(
        ['fit', 'input', 'prototype', 'label', 'count', 'share'], rows))
    return [*summary, f'wrote {out}']


def _compare(sets: Sequence[TrackSet], aligned: Sequence[Aligned], config: PrototypeConfig,
             stats_config: StatisticsConfig, fit_on: str, out: Path,
             rng: np.random.Generator) -> list[list[object]]:
    """Write the comparison figures and tables; return the shared-fit prototype rows."""
    from uav_predict.analysis import plots
    if fit_on == 'union':
        # Equal weight per input, so a large real set does not drown a small synthetic one
        # (or the reverse): the same number of samples from each, drawn with replacement
        # from an input that has fewer.
        per_input = min(config.max_fit_samples // len(sets), max(len(a) for a in aligned))
        parts = [a.points[rng.choice(len(a), per_input, replace=len(a) < per_input)]
                 for a in aligned]
        training = np.concatenate(parts)
    else:
        training = aligned[[s.name for s in sets].index(fit_on)].points
    prototypes = fit_prototypes(training, config, rng=rng)
    assignments = [prototypes.assign(a) for a in aligned]
    plots.plot_share_comparison(out / 'comparison_prototypes.png', sets, aligned, assignments,
                          prototypes, fit_on, rng)
    share_rows: list[list[object]] = []
    for track_set, assignment in zip(sets, assignments, strict=True):
        share_rows += _share_rows(fit_on, track_set.name, prototypes, assignment)

    statistics = [compute_statistics(s.tracks, stats_config) for s in sets]
    reference = statistics[0]
    divergences = [compare_statistics(reference, other, stats_config)
                   for other in statistics[1:]]
    rows: list[list[object]] = []
    for other, result in zip(sets[1:], divergences, strict=True):
        for d in result:
            rows.append([sets[0].name, other.name, d.quantity, d.unit, d.count_a, d.count_b,
                         f'{d.median_a:.4g}', f'{d.median_b:.4g}', f'{d.zero_fraction_a:.4f}',
                         f'{d.zero_fraction_b:.4f}', f'{d.js_divergence_bits:.4f}',
                         f'{d.wasserstein:.4g}'])
    shares = np.array([prototypes.shares(a) for a in assignments])
    for i, other in enumerate(sets[1:], start=1):
        rows.append([sets[0].name, other.name, 'prototype_shares', 'share',
                     len(assignments[0]), len(assignments[i]), '', '', '', '',
                     f'{_share_divergence_bits(shares[0], shares[i]):.4f}', ''])
    for quantity in QUANTITIES:
        per_pair = [next(d for d in result if d.quantity == quantity) for result in divergences
                    if any(d.quantity == quantity for d in result)]
        plots.plot_quantity(out / f'comparison_{quantity}.png', quantity, sets, statistics,
                            per_pair, stats_config)
    header = ['reference', 'other', 'quantity', 'unit', 'count_reference', 'count_other',
              'median_reference', 'median_other', 'below_floor_reference', 'below_floor_other',
              'js_divergence_bits', 'wasserstein']
    atomic_write_text(out / 'comparison.csv', _csv_text(header, rows))
    atomic_write_text(out / 'comparison.md', _markdown(sets, rows, fit_on, shares,
                                                       prototypes.labels(), config))
    return share_rows
