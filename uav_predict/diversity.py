"""The ``uav-predict diversity`` subcommand: prototype analysis and sim-to-real comparison.

For every ``--data`` input (a uav_synth dataset folder, or Anti-UAV annotation files / folders)
the tracks are cut into ``--length``-frame sub-sequences, aligned and quantised into
``--prototypes`` prototypes (:mod:`uav_predict.prototypes`), and drawn in the paper's layout
(columns: data, aligned data, one panel per prototype with its share of samples).

With two or more inputs the first one is the reference and every other input is compared with
it: prototypes fitted on the union of all inputs (or on the input named by ``--fit-on``), the
share of each input's samples per prototype side by side, and the distributions of per-frame
speed, acceleration, turning angle and track length with their Jensen-Shannon divergence and
Wasserstein distance (:mod:`uav_predict.trajectory_stats`).

Outputs in ``--out`` (each file written atomically):

- ``diversity_<input>.png`` per input, ``prototypes.csv`` (shares per prototype: per-input fits
  with ``fit=own``, the shared fit with ``fit=<union|input name>``);
- with two or more inputs: ``comparison_prototypes.png``, ``comparison_<quantity>.png`` per
  quantity (histograms on shared bins and empirical CDFs), ``comparison.csv`` and
  ``comparison.md``.

Real annotations are split into runs of consecutive present frames; each run is one track.

Synthetic tracks are perfect; real ones carry label artefacts (jitter, interpolated stretches,
jumps). ``--augment TRAIN_CONFIG`` applies the ``augment:`` section of a training config to the
synthetic inputs, in consecutive ``--length``-frame chunks (the windows the model is trained
on; a remainder shorter than a chunk is dropped), so that they are compared with real data as
the model sees them. Annotations are never changed.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from scipy.spatial.distance import jensenshannon
from tqdm import tqdm

from uav_predict.annotations import annotation_files, read_sequence
from uav_predict.augment import AugmentConfig, augment_windows
from uav_predict.errors import UavPredictError
from uav_predict.prototypes import (
    Aligned,
    PrototypeConfig,
    Prototypes,
    SubSequences,
    align,
    cut_subsequences,
    fit_prototypes,
)
from uav_predict.trajectory_stats import (
    LABELS,
    LOG_SCALE,
    QUANTITIES,
    UNITS,
    Divergence,
    StatisticsConfig,
    TrajectoryStatistics,
    compare_statistics,
    compute_statistics,
    shared_bins,
    split_present_runs,
)
from uav_synth.dataset import MANIFEST_NAME, load_dataset
from uav_synth.files import atomic_path, atomic_write_text, check_writable_folder

MAX_DRAWN_TRACKS = 300
MAX_DRAWN_ALIGNED = 1500
MAX_DRAWN_MEMBERS = 150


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


def _looks_like_dataset(path: Path) -> bool:
    """Whether ``path`` is a uav_synth dataset folder (it holds the dataset manifest)."""
    return path.is_dir() and (path / MANIFEST_NAME).is_file()


def _load_synthetic(path: Path, name: str) -> TrackSet:
    dataset = load_dataset(path)
    tracks, sizes, rates = [], set(), set()
    for record in dataset.records:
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
    tracks, sizes = [], set()
    for file in tqdm(files, desc=f'reading {name}', unit='file', leave=False,
                     disable=len(files) < 20):
        sequence = read_sequence(file)
        sizes.add(tuple(int(s) for s in sequence.image_size_px))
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
    windows (observed part only, :func:`uav_predict.augment.augment_windows`) and put back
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
    if _looks_like_dataset(path):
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


# ----------------------------------------------------------------------------- figures


def _save(figure: Figure, path: Path) -> None:
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format='png', dpi=110)


def _aligned_limits(aligned: Sequence[np.ndarray], prototypes: Prototypes) -> tuple[
        tuple[float, float], tuple[float, float]]:
    """Axis limits covering the bulk (1st..99th percentile) of aligned points and prototypes."""
    parts = [a.reshape(-1, 2) for a in aligned if len(a)] + [prototypes.points.reshape(-1, 2)]
    points = np.concatenate(parts)
    low = np.minimum(np.percentile(points, 1, axis=0), prototypes.points.reshape(-1, 2).min(0))
    high = np.maximum(np.percentile(points, 99, axis=0), prototypes.points.reshape(-1, 2).max(0))
    span = float(max(high[0] - low[0], high[1] - low[1], 1e-6))
    centre = (low + high) / 2.0
    half = 0.55 * span
    return ((centre[0] - half, centre[0] + half), (centre[1] - half, centre[1] + half))


def _lines(ax: Axes, tracks: Sequence[np.ndarray], **kwargs: object) -> None:
    # One LineCollection instead of thousands of plot() calls keeps big inputs fast.
    if len(tracks):
        ax.add_collection(LineCollection([np.asarray(t) for t in tracks], **kwargs))


def _subsample(count: int, limit: int, rng: np.random.Generator) -> np.ndarray:
    return np.sort(rng.choice(count, limit, replace=False)) if count > limit else np.arange(count)


def _draw_prototype(ax: Axes, prototype: np.ndarray, members: np.ndarray, colour: str,
                    limits: tuple[tuple[float, float], tuple[float, float]]) -> None:
    _lines(ax, list(members), colors='0.6', linewidths=0.4, alpha=0.35)
    ax.plot(prototype[:, 0], prototype[:, 1], '-o', color=colour, lw=2.0, ms=2.5)
    ax.plot(prototype[:1, 0], prototype[:1, 1], 'ks', ms=4)
    ax.set_xlim(*limits[0])
    ax.set_ylim(limits[1][1], limits[1][0])  # aligned y follows image v: down, as on screen
    ax.set_aspect('equal')
    ax.set_xticks([])
    ax.set_yticks([])


def plot_diversity(path: Path, track_set: TrackSet, aligned: Aligned, prototypes: Prototypes,
                   assignment: np.ndarray, rng: np.random.Generator) -> None:
    """The paper's layout: data | aligned data | prototype 1 .. K (share in each title)."""
    k = prototypes.count
    figure = Figure(figsize=(2.1 * (k + 2), 2.9), layout='constrained')
    axes = figure.subplots(1, k + 2)
    shares = prototypes.shares(assignment)
    labels = prototypes.labels()

    data_ax = axes[0]
    drawn = _subsample(len(track_set.tracks), MAX_DRAWN_TRACKS, rng)
    _lines(data_ax, [track_set.tracks[i] for i in drawn], linewidths=0.6,
           colors=[f'C{i % 10}' for i in range(len(drawn))])
    if len(track_set.image_sizes_px) == 1:
        width, height = track_set.image_sizes_px[0]
        data_ax.set_xlim(0, width)
        data_ax.set_ylim(height, 0)
    else:
        data_ax.autoscale()
        data_ax.invert_yaxis()
    data_ax.set_aspect('equal')
    data_ax.set_title(f'Data\n{len(track_set.tracks)} tracks ({len(drawn)} drawn)', fontsize=9)
    data_ax.set_xlabel('u / px', fontsize=8)
    data_ax.set_ylabel('v / px', fontsize=8)
    data_ax.tick_params(labelsize=6)

    limits = _aligned_limits([aligned.points], prototypes)
    aligned_ax = axes[1]
    shown = _subsample(len(aligned), MAX_DRAWN_ALIGNED, rng)
    _lines(aligned_ax, list(aligned.points[shown]), colors='C0', linewidths=0.3, alpha=0.25)
    aligned_ax.set_xlim(*limits[0])
    aligned_ax.set_ylim(limits[1][1], limits[1][0])
    aligned_ax.set_aspect('equal')
    aligned_ax.set_title(f'Aligned data\n{len(aligned)} samples', fontsize=9)
    aligned_ax.tick_params(labelsize=6)

    for j in range(k):
        ax = axes[j + 2]
        members = np.flatnonzero(assignment == j)
        members = members[_subsample(len(members), MAX_DRAWN_MEMBERS, rng)]
        _draw_prototype(ax, prototypes.points[j], aligned.points[members], 'C3', limits)
        ax.set_title(f'P{j + 1}: {labels[j]}\n{shares[j]:.1%} of samples', fontsize=9)
    figure.suptitle(f'{track_set.name} ({track_set.kind}): {len(track_set.tracks)} tracks, '
                    f'{len(aligned)} sub-sequences of {prototypes.points.shape[1]} frames; '
                    'prototypes', fontsize=10)
    _save(figure, path)


def plot_share_comparison(path: Path, sets: Sequence[TrackSet], analyses: Sequence[Aligned],
                          assignments: Sequence[np.ndarray], prototypes: Prototypes,
                          fit_on: str, rng: np.random.Generator) -> None:
    """Shared prototypes (top row) and each input's share per prototype (bar plot)."""
    k = prototypes.count
    figure = Figure(figsize=(max(2.0 * k, 8.0), 5.6), layout='constrained')
    grid = figure.add_gridspec(2, k, height_ratios=(1.0, 1.1))
    limits = _aligned_limits([a.points for a in analyses], prototypes)
    labels = prototypes.labels()
    shares = np.array([prototypes.shares(a) for a in assignments])  # [I, K]
    for j in range(k):
        ax = figure.add_subplot(grid[0, j])
        members = [a.points[asg == j] for a, asg in zip(analyses, assignments, strict=True)]
        pooled = np.concatenate(members)  # one entry per input, never empty
        pooled = pooled[_subsample(len(pooled), MAX_DRAWN_MEMBERS, rng)]
        _draw_prototype(ax, prototypes.points[j], pooled, 'C3', limits)
        per_input = ' / '.join(f'{s:.0%}' for s in shares[:, j])
        ax.set_title(f'P{j + 1}: {labels[j]}\n{per_input}', fontsize=8)
    bars = figure.add_subplot(grid[1, :])
    width = 0.8 / len(sets)
    x = np.arange(k)
    for i, track_set in enumerate(sets):
        bars.bar(x + (i - (len(sets) - 1) / 2) * width, shares[i] * 100.0, width,
                 label=f'{track_set.name} ({track_set.kind}, {len(assignments[i])} samples)',
                 color=f'C{i}')
    bars.set_xticks(x, [f'P{j + 1}\n{labels[j]}' for j in range(k)], fontsize=8)
    bars.set_ylabel('share of samples / %')
    bars.legend(fontsize=8)
    bars.grid(axis='y', alpha=0.3)
    names = ' / '.join(s.name for s in sets)
    figure.suptitle(f'Prototypes fitted on {fit_on}; shares {names}', fontsize=10)
    _save(figure, path)


def plot_quantity(path: Path, quantity: str, sets: Sequence[TrackSet],
                  statistics: Sequence[TrajectoryStatistics], divergences: Sequence[Divergence],
                  config: StatisticsConfig) -> None:
    """Histograms on shared bins (left) and empirical CDFs (right) of one quantity."""
    values = [s.values(quantity) for s in statistics]
    present = [v for v in values if v.size]
    if not present:
        return
    log = LOG_SCALE[quantity]
    floor = config.log_floor(quantity)
    edges = shared_bins(present, bins=config.bins, log=log, floor=floor)
    # Fixed margins: constrained layout would draw the log-scale ticks twice per save.
    figure = Figure(figsize=(10.0, 3.8))
    figure.subplots_adjust(left=0.07, right=0.98, bottom=0.14, top=0.85, wspace=0.22)
    hist_ax, cdf_ax = figure.subplots(1, 2)
    for i, (track_set, v) in enumerate(zip(sets, values, strict=True)):
        if not v.size:
            continue
        counts, _ = np.histogram(v, bins=edges)
        probability = counts / counts.sum()
        label = f'{track_set.name}: n={v.size}, median {np.median(v):.3g}'
        below = float(np.mean(v < floor))
        if log and below > 0:
            label += f', {below:.1%} < {floor:g}'
        if log:
            hist_ax.stairs(probability[1:], edges[1:], color=f'C{i}', lw=1.5, label=label)
        else:
            hist_ax.stairs(probability, edges, color=f'C{i}', lw=1.5, label=label)
        ordered = np.sort(v)
        cdf_ax.step(np.maximum(ordered, floor) if log else ordered,
                    np.arange(1, v.size + 1) / v.size, where='post', color=f'C{i}')
    unit = UNITS[quantity]
    for ax in (hist_ax, cdf_ax):
        ax.set_xlabel(f'{LABELS[quantity]} / {unit}')
        if log:
            ax.set_xscale('log')
        ax.grid(alpha=0.3)
    hist_ax.set_ylabel('probability per bin')
    cdf_ax.legend(*hist_ax.get_legend_handles_labels(), fontsize=7, loc='best')
    cdf_ax.set_ylabel('empirical CDF')
    if log and any(np.any(v < floor) for v in present):
        hist_ax.set_title(f'values < {floor:g} not drawn (log axis)', fontsize=8)
        cdf_ax.set_title(f'values < {floor:g} drawn at {floor:g}', fontsize=8)
    text = '; '.join(f'{sets[0].name} vs {sets[i + 1].name}: JS {d.js_divergence_bits:.3f} bit, '
                     f'W {d.wasserstein:.3g} {unit}' for i, d in enumerate(divergences))
    figure.suptitle(f'{LABELS[quantity]}: {text}', fontsize=9)
    _save(figure, path)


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


# ----------------------------------------------------------------------------- command line


def configure_parser(parser: argparse.ArgumentParser) -> None:
    defaults = PrototypeConfig()
    parser.add_argument('--data', type=Path, action='append', required=True,
                        help='uav_synth dataset folder, or Anti-UAV annotation file/folder; '
                             'repeat to compare (the first is the reference)')
    parser.add_argument('--name', action='append', default=None,
                        help='display name per --data, in the same order (default: the '
                             'folder or file name)')
    parser.add_argument('--out', type=Path, required=True, help='output folder')
    parser.add_argument('--prototypes', type=int, default=defaults.prototypes,
                        help='number of prototypes (default %(default)s)')
    parser.add_argument('--length', type=int, default=defaults.length,
                        help='frames per sub-sequence (default %(default)s)')
    parser.add_argument('--stride', type=int, default=defaults.stride,
                        help='frames between sub-sequence starts (default %(default)s)')
    parser.add_argument('--scale', choices=('path_length', 'chord', 'none'),
                        default=defaults.scale, help='scale normalisation (default %(default)s)')
    parser.add_argument('--min-scale-px', type=float, default=defaults.min_scale_px,
                        help='lower clamp of the scale, px (default %(default)s)')
    parser.add_argument('--fit-on', default='union',
                        help='with several inputs: fit the shared prototypes on "union" '
                             '(default) or on the input with this name')
    parser.add_argument('--seed', type=int, default=0, help='random seed (default 0)')
    parser.add_argument('--augment', type=Path, default=None, metavar='TRAIN_CONFIG',
                        help='apply the augment: section of this training config to synthetic '
                             'inputs (label artefacts as in training), per --length frames')


def run(args: argparse.Namespace) -> int:
    check_writable_folder(args.out)  # before any data is loaded: a bad --out fails at once
    config = PrototypeConfig(length=args.length, stride=args.stride, prototypes=args.prototypes,
                             scale=args.scale, min_scale_px=args.min_scale_px)
    stats_config = StatisticsConfig()
    paths: list[Path] = list(args.data)
    if args.name is not None and len(args.name) != len(paths):
        msg = f'{len(args.name)} --name given for {len(paths)} --data inputs'
        raise UavPredictError(msg)
    names = _unique_names(args.name or [_default_name(p) for p in paths])
    if args.fit_on != 'union' and args.fit_on not in names:
        msg = f'--fit-on {args.fit_on!r} is neither "union" nor an input name ({", ".join(names)})'
        raise UavPredictError(msg)
    out: Path = args.out
    sets = [load_track_set(p, name=n) for p, n in zip(paths, names, strict=True)]
    if args.augment is not None:
        from uav_predict.training import load_run_config
        augment = load_run_config(args.augment).augment
        sets = [dataclasses.replace(s, tracks=augment_tracks(
                    s.tracks, augment, config.length, np.random.default_rng([args.seed, 99, i])))
                if s.kind == 'synthetic' else s for i, s in enumerate(sets)]
        for s in sets:
            if not s.tracks:
                msg = f'{s.name}: no track of at least {config.length} frames to augment'
                raise UavPredictError(msg)
    cut = [analyse(s.tracks, config) for s in sets]
    rows: list[list[object]] = []
    for i, (track_set, (_, aligned)) in enumerate(
            tqdm(list(zip(sets, cut, strict=True)), desc='prototypes', unit='input')):
        rng = np.random.default_rng([args.seed, i])
        if len(aligned) < config.prototypes:
            msg = (f'{track_set.name}: {len(aligned)} sub-sequences of {config.length} frames '
                   f'are too few for {config.prototypes} prototypes')
            raise UavPredictError(msg)
        prototypes = fit_prototypes(aligned, config, rng=rng)
        assignment = prototypes.assign(aligned)
        plot_diversity(out / f'diversity_{track_set.name}.png', track_set, aligned, prototypes,
                       assignment, rng)
        rows += _share_rows('own', track_set.name, prototypes, assignment)
        tqdm.write(f'{track_set.name}: {len(track_set.tracks)} tracks, {len(aligned)} '
                   f'sub-sequences, quantisation error {prototypes.quantisation_error:.4g}')
    if len(sets) >= 2:
        rows += _compare(sets, [a for _, a in cut], config, stats_config, args.fit_on, out,
                         np.random.default_rng([args.seed, len(sets)]))
    atomic_write_text(out / 'prototypes.csv', _csv_text(
        ['fit', 'input', 'prototype', 'label', 'count', 'share'], rows))
    print(f'wrote {out}')
    return 0


def _compare(sets: Sequence[TrackSet], aligned: Sequence[Aligned], config: PrototypeConfig,
             stats_config: StatisticsConfig, fit_on: str, out: Path,
             rng: np.random.Generator) -> list[list[object]]:
    """Write the comparison figures and tables; return the shared-fit prototype rows."""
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
    plot_share_comparison(out / 'comparison_prototypes.png', sets, aligned, assignments,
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
        plot_quantity(out / f'comparison_{quantity}.png', quantity, sets, statistics, per_pair,
                      stats_config)
    header = ['reference', 'other', 'quantity', 'unit', 'count_reference', 'count_other',
              'median_reference', 'median_other', 'below_floor_reference', 'below_floor_other',
              'js_divergence_bits', 'wasserstein']
    atomic_write_text(out / 'comparison.csv', _csv_text(header, rows))
    atomic_write_text(out / 'comparison.md', _markdown(sets, rows, fit_on, shares,
                                                       prototypes.labels(), config))
    return share_rows
