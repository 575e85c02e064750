"""Trajectory-prediction metrics, pure numpy, computed from predictions and ground truth only.

Per window, at horizon ``h`` frames after the last observation:

- **FDE@h**: Euclidean distance, px, of the point forecast (the mixture mean) at step ``h``
  from the truth; mean, population standard deviation (the paper's sigma_FDE) and median.
- **ADE@h**: mean Euclidean distance over steps ``1..h``.
- **NLL@h**: ``-log p(truth at h)`` under the mixture, nats, by log-sum-exp (no floor).
- **Coverage@h**: fraction of truths inside the 1σ / 2σ ellipse of the moment-matched Gaussian
  (``d^2 <= 2.2958`` / ``6.1801``; nominal 68.27 % / 95.45 %).
- **HDR coverage@h**: the same for the mixture's own highest-density regions, estimated from
  :data:`HDR_SAMPLES` draws, the same number per component (:func:`mass_below`), seeded per
  window key so a window scores the same in any order and subset, offline and live.
- **Calibration curve@h** (``calibration.csv``): HDR coverage at :data:`CALIBRATION_LEVELS`.

:func:`score_predictions` is the one place these are computed; the offline evaluation and
the live ROS evaluator both call it with ``(Prediction, future_px, clean)``. Why the HDR and
not the ellipse is the calibration figure of a mixture: docs/EVALUATION.md.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import astuple, dataclass, fields, replace

import numpy as np
from scipy.stats import chi2

from uav_predict.errors import EvaluationError
from uav_predict.predictors.base import Prediction

COVERAGE_PROBABILITIES = (0.6827, 0.9545)
"""Probability mass of +-1 and +-2 sigma of a 1-D Gaussian, used for the 2-D ellipses."""
D2_1SIGMA = float(chi2.ppf(COVERAGE_PROBABILITIES[0], 2))
"""Squared Mahalanobis radius of the 2-D region holding 68.27 % (2.2958)."""
D2_2SIGMA = float(chi2.ppf(COVERAGE_PROBABILITIES[1], 2))
"""Squared Mahalanobis radius of the 2-D region holding 95.45 % (6.1801)."""

CALIBRATION_LEVELS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.6827, 0.8, 0.9, 0.9545, 0.99)
"""Nominal probability of the highest-density regions on the calibration curve."""

HDR_SAMPLES = 400
"""Monte-Carlo draws per window for a mixture's HDR coverage (and its drawn regions)."""
HDR_SEED = 0
_HDR_CHUNK = 1024

SUBSETS = ('all', 'clean')


@dataclass(frozen=True)
class MetricRow:
    """One line of ``metrics.csv``: one model, subset and horizon.

    Attributes:
        model: Predictor name.
        subset: ``all`` or ``clean``.
        horizon: Future step scored, frames.
        fde_mean: Mean FDE, pixels.
        fde_std: Standard deviation of the FDE (ddof=0), pixels.
        fde_median: Median FDE, pixels.
        ade_mean: Mean ADE over steps 1..horizon, pixels.
        nll_mean: Mean negative log-likelihood of the true point at ``horizon``, nats.
        coverage_1sigma: Fraction of true points inside the 68.27 % ellipse.
        coverage_2sigma: Fraction of true points inside the 95.45 % ellipse.
        hdr_coverage_1sigma: Fraction inside the mixture's 68.27 % highest-density region.
        hdr_coverage_2sigma: Fraction inside the mixture's 95.45 % highest-density region.
        windows: Number of windows in the subset.
        model_share: Share of the subset's forecasts the learned model made (not its
            short-history fallback); 0 for a classical predictor.
    """

    model: str
    subset: str
    horizon: int
    fde_mean: float
    fde_std: float
    fde_median: float
    ade_mean: float
    nll_mean: float
    coverage_1sigma: float
    coverage_2sigma: float
    hdr_coverage_1sigma: float
    hdr_coverage_2sigma: float
    windows: int
    model_share: float = 0.0


METRIC_COLUMNS = tuple(f.name for f in fields(MetricRow))
"""The ``metrics.csv`` header, in order."""


@dataclass(frozen=True)
class CalibrationRow:
    """One line of ``calibration.csv``: the HDR coverage of one model at one nominal level.

    Attributes:
        model: Predictor name.
        subset: ``all`` or ``clean``.
        horizon: Future step scored, frames.
        level: Nominal probability of the highest-density region.
        coverage: Fraction of true points inside it.
        windows: Number of windows in the subset.
    """

    model: str
    subset: str
    horizon: int
    level: float
    coverage: float
    windows: int


CALIBRATION_COLUMNS = tuple(f.name for f in fields(CalibrationRow))
"""The ``calibration.csv`` header, in order."""


def displacement_errors(point_px: np.ndarray, future_px: np.ndarray) -> np.ndarray:
    """``[W, N]`` Euclidean errors, pixels, of ``[W, N, 2]`` forecasts against the truth."""
    return np.linalg.norm(point_px - future_px, axis=-1)


def _inverse_and_logdet(cov_px2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form inverse and log-determinant of ``[..., 2, 2]`` covariances."""
    a, b, c = cov_px2[..., 0, 0], 0.5 * (cov_px2[..., 0, 1] + cov_px2[..., 1, 0]), \
        cov_px2[..., 1, 1]
    det = a * c - b * b
    if not np.all((det > 0) & (a > 0)):
        msg = 'a predicted covariance is not positive definite'
        raise EvaluationError(msg)
    inverse = np.stack([np.stack([c, -b], -1), np.stack([-b, a], -1)], -2) / det[..., None, None]
    return inverse, np.log(det)


def _quadratic_form(diff: np.ndarray, inverse: np.ndarray) -> np.ndarray:
    """``diff^T inverse diff`` over broadcast ``[..., 2]`` / ``[..., 2, 2]``, written out.

    Elementwise products instead of an einsum, which is slow on broadcast shapes such as the
    ``[W, samples, K]`` of the HDR thresholds.
    """
    dx, dy = diff[..., 0], diff[..., 1]
    return (inverse[..., 0, 0] * dx * dx + 2.0 * inverse[..., 0, 1] * dx * dy
            + inverse[..., 1, 1] * dy * dy)


def mahalanobis_sq(mean_px: np.ndarray, cov_px2: np.ndarray, point_px: np.ndarray) -> np.ndarray:
    """``[...]`` squared Mahalanobis distance of ``[..., 2]`` points under ``N(mean, cov)``."""
    inverse, _ = _inverse_and_logdet(cov_px2)
    return _quadratic_form(point_px - mean_px, inverse)


def gaussian_log_prob(mean_px: np.ndarray, cov_px2: np.ndarray,
                      point_px: np.ndarray) -> np.ndarray:
    """``[...]`` log density of ``[..., 2]`` points under 2-D Gaussians, log(1/px^2)."""
    inverse, logdet = _inverse_and_logdet(cov_px2)
    d2 = _quadratic_form(point_px - mean_px, inverse)
    return -math.log(2.0 * math.pi) - 0.5 * logdet - 0.5 * d2


def mixture_log_prob(mean_px: np.ndarray, cov_px2: np.ndarray, weight: np.ndarray,
                     point_px: np.ndarray) -> np.ndarray:
    """``[...]`` log density of points under Gaussian mixtures, with a stable log-sum-exp.

    Args:
        mean_px: ``[..., K, 2]`` component means.
        cov_px2: ``[..., K, 2, 2]`` component covariances.
        weight: ``[..., K]`` mixture weights (summing to 1; zero weights allowed).
        point_px: ``[..., 2]`` evaluation points.
    """
    component = gaussian_log_prob(mean_px, cov_px2, point_px[..., None, :])  # [..., K]
    with np.errstate(divide='ignore'):
        log_joint = np.log(weight) + component
    peak = np.max(log_joint, axis=-1, keepdims=True)
    return peak[..., 0] + np.log(np.sum(np.exp(log_joint - peak), axis=-1))


def _stratified_log_densities(mean_px: np.ndarray, cov_px2: np.ndarray, weight: np.ndarray, *,
                              samples: int, seed: int, keys: np.ndarray | None
                              ) -> Iterator[tuple[slice, np.ndarray]]:
    """``(windows, [n, K, s] log densities)`` of ``s = ceil(samples / K)`` points drawn from
    *each* of the ``K`` components of each mixture, in chunks of windows (see
    :func:`hdr_log_density_thresholds` for ``seed`` and ``keys``)."""
    W, K = weight.shape
    per_component = max(math.ceil(samples / K), 1)
    rng = np.random.default_rng(seed) if keys is None else None
    chunk = max(_HDR_CHUNK * HDR_SAMPLES // (K * per_component), 1)
    for start in range(0, W, chunk):
        part = slice(start, min(start + chunk, W))
        m, c, w = mean_px[part], cov_px2[part], weight[part]
        n = m.shape[0]
        if keys is None:
            assert rng is not None
            z = rng.standard_normal((n, K, per_component, 2))
        else:
            z = np.empty((n, K, per_component, 2))
            for row, key in enumerate(keys[part].tolist()):
                z[row] = np.random.default_rng((seed, key)).standard_normal(
                    (K, per_component, 2))
        drawn = m[:, :, None] + np.einsum('nkij,nksj->nksi', np.linalg.cholesky(c), z)
        log_prob = mixture_log_prob(m[:, None], c[:, None], w[:, None],
                                    drawn.reshape(n, K * per_component, 2))
        yield part, log_prob.reshape(n, K, per_component)


def hdr_log_density_thresholds(mean_px: np.ndarray, cov_px2: np.ndarray, weight: np.ndarray,
                               probabilities: Sequence[float] = COVERAGE_PROBABILITIES, *,
                               samples: int = HDR_SAMPLES, seed: int = HDR_SEED,
                               keys: np.ndarray | None = None) -> np.ndarray:
    """``[W, P]`` log densities bounding the mixtures' highest-density regions (for drawing).

    The region of probability ``p`` is where the mixture's log density is at least the
    threshold: the ``1 - p`` quantile of the mixture's log density, estimated from the same
    stratified draws as :func:`mass_below` (each draw weighted by its component's weight over
    the draws per component; seeded Monte Carlo).

    Args:
        mean_px: ``[W, K, 2]`` component means (one future step).
        cov_px2: ``[W, K, 2, 2]`` component covariances.
        weight: ``[W, K]`` mixture weights.
        probabilities: Probability mass of each region.
        samples: Monte-Carlo samples per window.
        seed: Seed of the samples.
        keys: ``[W]`` non-negative integers naming the windows (:meth:`Windows.keys
            <uav_predict.data.windows.Windows.keys>`): each window's samples then come from a
            generator seeded ``(seed, key)``, independent of the other windows and their order.
            None: one stream for all, in window order.
    """
    W, K = weight.shape
    share = weight / weight.sum(axis=1, keepdims=True)
    thresholds = np.empty((W, len(probabilities)))
    for part, log_prob in _stratified_log_densities(mean_px, cov_px2, weight, samples=samples,
                                                    seed=seed, keys=keys):
        n, _, per_component = log_prob.shape
        flat = log_prob.reshape(n, -1)
        order = np.argsort(flat, axis=1)
        mass = np.repeat(share[part] / per_component, per_component, axis=1)  # [n, K s]
        cumulative = np.cumsum(np.take_along_axis(mass, order, axis=1), axis=1)
        sorted_log_prob = np.take_along_axis(flat, order, axis=1)
        for j, p in enumerate(probabilities):
            # the lowest density whose cumulative mass from below reaches 1 - p
            index = np.minimum((cumulative < 1.0 - p).sum(axis=1), K * per_component - 1)
            thresholds[part, j] = sorted_log_prob[np.arange(n), index]
    return thresholds


def hdr_inside(mean_px: np.ndarray, cov_px2: np.ndarray, weight: np.ndarray,
               point_px: np.ndarray, probabilities: Sequence[float] = COVERAGE_PROBABILITIES, *,
               samples: int = HDR_SAMPLES, seed: int = HDR_SEED,
               keys: np.ndarray | None = None) -> np.ndarray:
    """``[W, P]`` whether each true point lies in the mixture's highest-density regions.

    Args:
        mean_px: ``[W, K, 2]`` component means (one future step).
        cov_px2: ``[W, K, 2, 2]`` component covariances.
        weight: ``[W, K]`` mixture weights.
        point_px: ``[W, 2]`` true points.
        probabilities: Probability mass of each region.
        samples: Monte-Carlo samples per window (mixtures only; rounded up to a multiple of
            the component count).
        seed: Seed of the samples.
        keys: Per-window sample streams, see :func:`hdr_log_density_thresholds`.

    With ``K == 1`` the regions are the exact ellipses ``d^2 <= chi2.ppf(p, 2)``. For a
    mixture, the true point is inside the region of probability ``p`` when the share of the
    mixture's mass with a lower density than the point's is above ``1 - p``
    (:func:`mass_below`: the same number of draws from each component, which removes the
    Monte-Carlo bias that drawing each point's component left in the tails).
    """
    if weight.shape[1] == 1:
        d2 = mahalanobis_sq(mean_px[:, 0], cov_px2[:, 0], point_px)
        return np.stack([d2 <= chi2.ppf(p, 2) for p in probabilities], axis=1)
    outside_mass = np.asarray([1.0 - p for p in probabilities])
    below = mass_below(mean_px, cov_px2, weight, point_px, samples=samples, seed=seed, keys=keys)
    return below[:, None] > outside_mass[None, :]


def mass_below(mean_px: np.ndarray, cov_px2: np.ndarray, weight: np.ndarray,
               point_px: np.ndarray, *, samples: int = HDR_SAMPLES, seed: int = HDR_SEED,
               keys: np.ndarray | None = None) -> np.ndarray:
    """``[W]`` share of each mixture's mass where its density is below that at ``point_px``.

    The point is inside the highest-density region of probability ``p`` exactly when this
    share exceeds ``1 - p``. Estimated by stratified Monte Carlo: ``ceil(samples / K)`` points
    drawn from *each* component, their shares below the point's density weighted by the
    component weights (ties count half). Drawing which component a point comes from would add
    the noise of the component counts; for the default model that noise dominated near the
    2-sigma level, because its wide low-weight component (label jumps) puts the mass below
    most true points just above 1 - 0.9545 (on 3000 Anti-UAV410 val windows at 12 frames,
    2-sigma coverage from 400 draws: 0.918 drawing components, 0.944 stratified, against
    0.945 from 20,000 draws drawing components).

    Args: as :func:`hdr_inside` (``keys``: each window's draws from a generator seeded
        ``(seed, key)``).
    """
    share = weight / weight.sum(axis=1, keepdims=True)
    point_log_prob = mixture_log_prob(mean_px, cov_px2, weight, point_px)  # [W]
    out = np.empty(weight.shape[0])
    for part, log_prob in _stratified_log_densities(mean_px, cov_px2, weight, samples=samples,
                                                    seed=seed, keys=keys):
        point = point_log_prob[part, None, None]
        below = (log_prob < point).sum(axis=2) + 0.5 * (log_prob == point).sum(axis=2)
        out[part] = (share[part] * below).sum(axis=1) / log_prob.shape[2]
    return out


def _check(model: str, prediction: Prediction, future_px: np.ndarray, clean: np.ndarray,
           horizons: Sequence[int]) -> None:
    if prediction.batch == 0:
        msg = f'{model}: nothing to score (zero windows)'
        raise EvaluationError(msg)
    W = prediction.batch
    if future_px.ndim != 3 or future_px.shape[0] != W or future_px.shape[2] != 2:
        msg = (f'{model}: future_px must be [W={W}, N, 2] to match the predictions, '
               f'got {future_px.shape}')
        raise EvaluationError(msg)
    if clean.shape != (W,):
        msg = f'{model}: clean mask must be [W={W}], got {clean.shape}'
        raise EvaluationError(msg)
    longest = max(horizons)
    if prediction.horizon < longest or future_px.shape[1] < longest:
        msg = (f'{model}: horizon {longest} needs {longest} predicted and true future steps, '
               f'got {prediction.horizon} predicted and {future_px.shape[1]} true')
        raise EvaluationError(msg)
    for label, array in (('mean', prediction.mean_px), ('covariance', prediction.cov_px2),
                         ('weight', prediction.weight)):
        if not np.all(np.isfinite(array)):
            msg = f'{model}: predictions contain non-finite {label} values'
            raise EvaluationError(msg)
    # a negative weight made the mixture's log density NaN: NLL nan, and the window counted
    # as outside every highest-density region (no sample's density compares below a NaN)
    if (prediction.weight < 0).any():
        msg = (f'{model}: predictions contain negative mixture weights (smallest '
               f'{prediction.weight.min():.3g})')
        raise EvaluationError(msg)
    total = prediction.weight.sum(axis=-1)
    if np.abs(total - 1.0).max() > 1e-6:
        msg = (f'{model}: mixture weights must sum to 1 over the components, found sums '
               f'from {total.min():.6g} to {total.max():.6g}')
        raise EvaluationError(msg)
    if not np.all(np.isfinite(future_px)):
        msg = f'{model}: ground-truth future points contain NaN or inf'
        raise EvaluationError(msg)


def score_predictions(model: str, prediction: Prediction, future_px: np.ndarray,
                      clean: np.ndarray, horizons: Sequence[int] = (8, 10, 12), *,
                      calibration: list[CalibrationRow] | None = None,
                      keys: np.ndarray | None = None,
                      hdr_samples: int = HDR_SAMPLES,
                      from_model: np.ndarray | None = None) -> list[MetricRow]:
    """Every metric of one model, on the ``all`` and ``clean`` subsets, at every horizon.

    Args:
        model: Name written to the ``model`` column.
        prediction: ``W`` predictions of at least ``max(horizons)`` steps.
        future_px: ``[W, N, 2]`` true future positions, pixels.
        clean: ``[W]`` bool mask of the clean subset (``data.windows.clean_mask``).
        horizons: Future steps to score, frames (1-based).
        calibration: If given, the calibration curve of every subset and horizon is appended
            to it (same Monte-Carlo samples as the HDR coverage, which it does not change).
        keys: ``[W]`` window keys (:meth:`uav_predict.data.windows.Windows.keys`): the HDR samples
            of each window (and horizon) then depend on nothing else, so a window scores the
            same in any order or subset. None: one seeded stream in window order.
        hdr_samples: Monte-Carlo draws per window for a mixture's HDR coverage, spread
            evenly over its components (more: less Monte-Carlo noise, proportionally slower).
        from_model: ``[W]`` True where a learned model made the forecast (``model_share``).

    Returns:
        One row per subset and horizon; a subset without windows yields no rows.

    Raises:
        EvaluationError: On zero windows, mismatched shapes, non-finite predictions or
            covariances that are not positive definite.
    """
    future_px = np.asarray(future_px, dtype=float)
    clean = np.asarray(clean, dtype=bool)
    _check(model, prediction, future_px, clean, horizons)
    if not (isinstance(hdr_samples, int) and hdr_samples >= 10):
        msg = f'hdr_samples must be an integer >= 10, got {hdr_samples!r}'
        raise EvaluationError(msg)
    truth = future_px[:, :max(horizons)]  # [W, H, 2] px
    errors = displacement_errors(prediction.point_px()[:, :truth.shape[1]], truth)  # [W, H] px
    try:
        log_prob, d2, hdr = _densities(prediction, truth, horizons, keys, hdr_samples,
                                       calibration is not None)
    except EvaluationError as exc:
        msg = f'{model}: {exc}'
        raise EvaluationError(msg) from exc
    rows: list[MetricRow] = []
    for subset, mask in (('all', np.ones_like(clean)), ('clean', clean)):
        count = int(mask.sum())
        if count == 0:
            continue
        share = 0.0 if from_model is None else float(np.mean(np.asarray(from_model)[mask]))
        for h in horizons:
            rows.append(replace(_metric_row(model, subset, int(h), mask, errors, log_prob, d2,
                                            hdr[h]), model_share=share))
            if calibration is not None:
                inside = hdr[h][mask, len(COVERAGE_PROBABILITIES):]
                calibration.extend(
                    CalibrationRow(model, subset, int(h), float(level), float(covered), count)
                    for level, covered in zip(CALIBRATION_LEVELS, inside.mean(axis=0),
                                              strict=True))
    return rows


def _metric_row(model: str, subset: str, h: int, mask: np.ndarray, errors: np.ndarray,
                log_prob: np.ndarray, d2: np.ndarray, hdr: np.ndarray) -> MetricRow:
    """The metrics at horizon ``h`` of the windows in ``mask``, from their ``[W, H]``
    displacement errors, log densities and Mahalanobis distances and ``[W, >= 2]`` HDR
    coverage at ``h``."""
    fde = errors[mask, h - 1]
    return MetricRow(
        model=model, subset=subset, horizon=h,
        fde_mean=float(fde.mean()), fde_std=float(fde.std()),
        fde_median=float(np.median(fde)),
        ade_mean=float(errors[mask, :h].mean()),
        nll_mean=float(-log_prob[mask, h - 1].mean()),
        coverage_1sigma=float(np.mean(d2[mask, h - 1] <= D2_1SIGMA)),
        coverage_2sigma=float(np.mean(d2[mask, h - 1] <= D2_2SIGMA)),
        hdr_coverage_1sigma=float(np.mean(hdr[mask, 0])),
        hdr_coverage_2sigma=float(np.mean(hdr[mask, 1])),
        windows=int(mask.sum()))


def _densities(prediction: Prediction, truth: np.ndarray, horizons: Sequence[int],
               keys: np.ndarray | None, hdr_samples: int, with_calibration: bool
               ) -> tuple[np.ndarray, np.ndarray, dict[int, np.ndarray]]:
    """What :func:`score_predictions` needs of the predicted densities at the true points
    ``truth [W, H, 2]`` px: ``log_prob [W, H]``, the squared Mahalanobis distance under the
    moment-matched Gaussian ``d2 [W, H]``, and per horizon whether each window's truth is
    inside the HDR of every level (``[W, levels]``; the calibration levels appended when
    ``with_calibration``).

    Raises:
        EvaluationError: On bad ``keys`` or covariances that are not positive definite.
    """
    longest = truth.shape[1]
    log_prob = mixture_log_prob(prediction.mean_px[:, :longest],
                                prediction.cov_px2[:, :longest],
                                prediction.weight[:, :longest], truth)  # [W, H]
    d2 = mahalanobis_sq(prediction.point_px()[:, :longest],
                        prediction.moment_matched_cov_px2()[:, :longest], truth)
    # The quantile of each level comes from the same samples, so the extra levels leave
    # the 1- and 2-sigma columns exactly as they are on their own.
    levels = COVERAGE_PROBABILITIES + (CALIBRATION_LEVELS if with_calibration else ())
    if keys is not None:
        keys = np.asarray(keys, dtype=np.int64)
        if keys.shape != (prediction.batch,) or (keys < 0).any():
            msg = f'keys must be {prediction.batch} non-negative integers, got {keys.shape}'
            raise EvaluationError(msg)
    hdr = {h: hdr_inside(prediction.mean_px[:, h - 1], prediction.cov_px2[:, h - 1],
                         prediction.weight[:, h - 1], truth[:, h - 1], levels,
                         samples=hdr_samples, keys=None if keys is None else keys * 1024 + h)
           for h in horizons}
    return log_prob, d2, hdr


def rows_to_csv(rows: Sequence[MetricRow] | Sequence[CalibrationRow],
                columns: Sequence[str] = METRIC_COLUMNS) -> str:
    """CSV text: the header ``columns`` (:data:`METRIC_COLUMNS` for ``metrics.csv``,
    :data:`CALIBRATION_COLUMNS` for ``calibration.csv``), then one line per row."""
    lines = [','.join(columns)]
    for row in rows:
        values = []
        for value in astuple(row):
            values.append(repr(value) if isinstance(value, float) else str(value))
        lines.append(','.join(values))
    return '\n'.join(lines) + '\n'
