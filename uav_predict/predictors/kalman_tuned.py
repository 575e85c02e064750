"""``kalman_cv_tuned``: the CV Kalman filter with its process noise chosen in hindsight (an
oracle, for the tables only).

The bar a user comparing tools would set: the constant-velocity filter of
:mod:`uav_predict.predictors.kalman` with the white-noise acceleration variance ``accel_var``
tuned to the camera. Here it is tuned *on the evaluated windows themselves, with their
futures*: of the fixed grid :data:`ACCEL_VAR_GRID` (0.01 ... 10 px²/frame⁴, four log-spaced
values per decade, plus the paper's 0.5), the value with the lowest mean FDE at the largest
scored horizon over all windows is chosen, once per evaluation; that one filter then
predicts every window, so its row is exactly :class:`~uav_predict.predictors.kalman.KalmanCV`
with the chosen value. No causal forecaster can know that value in advance, so the row is an
oracle and is labelled as one wherever it is printed; it never runs online.

Because the grid holds the paper's 0.5, the oracle's FDE at the tuning horizon on all windows
is never above ``kalman_cv``'s; at other horizons and on the clean subset it can be above
(one value for the whole run, as a user tuning a filter to a camera gets one filter: tuning
per subset and horizon would make it a different filter in each cell of the table). The
grid's mean FDE on the clean windows is reported beside the choice, so the value they alone
would pick is visible.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from uav_predict.errors import EvaluationError
from uav_predict.predictors.base import ImageFrames, Prediction
from uav_predict.predictors.kalman import KalmanConfig, KalmanCV

ORACLE_NAME = 'kalman_cv_tuned'
ACCEL_VAR_GRID = tuple(sorted({*(float(f'{v:.3g}') for v in np.geomspace(0.01, 10.0, 13)),
                               KalmanConfig().accel_var}))
"""The searched ``accel_var`` values, px²/frame⁴: 0.01 ... 10, four per decade, and 0.5."""
BATCH = 4096
"""Windows per batch while the grid is scored."""


def grid_errors(observed_px: np.ndarray, future_px: np.ndarray, horizon: int,
                grid: Iterable[float] = ACCEL_VAR_GRID, *, batch_size: int = BATCH
                ) -> np.ndarray:
    """``[G, W]`` FDE, px, at step ``horizon`` of each ``[W, O, 2]`` window under the CV
    filter with each ``accel_var`` of ``grid`` (each filter is one linear map of the observed
    points, applied to the windows in batches).

    Raises:
        EvaluationError: On zero windows or futures shorter than ``horizon``.
    """
    values = [float(v) for v in grid]
    W = observed_px.shape[0]
    if W == 0:
        msg = f'{ORACLE_NAME}: no windows to choose the process noise on'
        raise EvaluationError(msg)
    if future_px.shape[0] != W or future_px.shape[1] < horizon:
        msg = (f'{ORACLE_NAME}: needs [W={W}, >= {horizon}, 2] future points, got '
               f'{future_px.shape}')
        raise EvaluationError(msg)
    errors = np.empty((len(values), W))
    filters = [KalmanCV(KalmanConfig(horizon=horizon, accel_var=v)) for v in values]
    truth = np.asarray(future_px, float)[:, horizon - 1]
    for start in range(0, W, batch_size):
        part = slice(start, start + batch_size)
        for g, kalman in enumerate(filters):
            point = kalman.predict(observed_px[part]).point_px()[:, horizon - 1]
            errors[g, part] = np.linalg.norm(point - truth[part], axis=1)
    return errors


@dataclass(frozen=True)
class Tuning:
    """What the oracle chose and on what.

    Attributes:
        accel_var: The chosen value, px²/frame⁴.
        grid: The searched values.
        fde_px: Mean FDE at ``horizon`` over all windows of each grid value.
        clean_fde_px: The same over the clean windows (not used to choose; empty when there
            are none or no clean mask was given).
        horizon: The step the FDE was taken at.
        windows: How many windows it was chosen on.
    """

    accel_var: float
    grid: tuple[float, ...]
    fde_px: tuple[float, ...]
    clean_fde_px: tuple[float, ...]
    horizon: int
    windows: int

    def notes(self) -> list[str]:
        """Lines for metrics.md and stdout."""
        grid = ', '.join(f'{v:g}' for v in self.grid)
        lines = [f'{ORACLE_NAME} is an ORACLE (chosen in hindsight on these windows, with '
                 f'their futures): the CV Kalman filter with accel_var {self.accel_var:g} '
                 f'px²/frame⁴, the lowest mean FDE@{self.horizon} on all {self.windows} '
                 f'windows of the grid {grid} px²/frame⁴ (kalman_cv uses 0.5)']
        for subset, fde in (('all', self.fde_px), ('clean', self.clean_fde_px)):
            if fde:
                curve = ', '.join(f'{v:g}: {f:.2f}' for v, f in zip(self.grid, fde,
                                                                       strict=True))
                lines.append(f'{ORACLE_NAME} grid, mean FDE@{self.horizon}/px on {subset} '
                             f'windows per accel_var: {curve}')
        return lines


def tune(observed_px: np.ndarray, future_px: np.ndarray, horizon: int,
         grid: Iterable[float] = ACCEL_VAR_GRID, clean: np.ndarray | None = None) -> Tuning:
    """The grid value with the lowest mean FDE at ``horizon`` over all windows (the smallest
    value on a tie); ``clean`` (``[W]`` bool), if given, only adds the clean windows' curve.

    Raises:
        EvaluationError: On zero windows or futures shorter than ``horizon``.
    """
    values = tuple(float(v) for v in grid)
    errors = grid_errors(observed_px, future_px, horizon, values)
    fde = errors.mean(axis=1)
    best = int(np.argmin(fde))
    mask = np.zeros(errors.shape[1], bool) if clean is None else np.asarray(clean, bool)
    clean_fde = tuple(errors[:, mask].mean(axis=1).tolist()) if mask.any() else ()
    return Tuning(values[best], values, tuple(fde.tolist()), clean_fde, horizon,
                  int(observed_px.shape[0]))


class HindsightKalmanCV:
    """``kalman_cv_tuned``: :class:`KalmanCV` with the ``accel_var`` :func:`tune` picks on the
    windows it is then scored on (see the module docstring). It predicts only after
    :meth:`tune_on`."""

    name = ORACLE_NAME
    min_observations = 1

    def __init__(self, horizon: int = 12, grid: Iterable[float] = ACCEL_VAR_GRID) -> None:
        self.horizon = horizon
        self.grid = tuple(float(v) for v in grid)
        self.tuning: Tuning | None = None
        self._kalman: KalmanCV | None = None

    def tune_on(self, observed_px: np.ndarray, future_px: np.ndarray, horizon: int,
                clean: np.ndarray | None = None) -> Tuning:
        """Choose ``accel_var`` on these windows (mean FDE at ``horizon``, all windows; see
        :func:`tune`)."""
        self.tuning = tune(observed_px, future_px, horizon, self.grid, clean)
        self._kalman = KalmanCV(KalmanConfig(horizon=self.horizon,
                                             accel_var=self.tuning.accel_var))
        return self.tuning

    def predict(self, observed_px: np.ndarray, frames: ImageFrames | None = None
                ) -> Prediction:
        """:meth:`KalmanCV.predict` with the chosen ``accel_var``.

        Raises:
            EvaluationError: Before :meth:`tune_on` (an oracle has nothing to predict with).
        """
        if self._kalman is None:
            msg = (f'{ORACLE_NAME} is an oracle tuned in hindsight on the evaluated windows: '
                   'only `uav-predict evaluate` can score it')
            raise EvaluationError(msg)
        return self._kalman.predict(observed_px)


def tune_oracles(predictors: Iterable[object], observed_px: np.ndarray,
                 future_px: np.ndarray, horizon: int, clean: np.ndarray | None = None) -> None:
    """Tune every :class:`HindsightKalmanCV` among ``predictors`` on these windows."""
    for predictor in predictors:
        if isinstance(predictor, HindsightKalmanCV):
            predictor.tune_on(observed_px, future_px, horizon, clean)


def oracle_notes(predictors: Iterable[object]) -> list[str]:
    """The :meth:`Tuning.notes` of every tuned :class:`HindsightKalmanCV` among
    ``predictors``."""
    return [line for p in predictors
            if isinstance(p, HindsightKalmanCV) and p.tuning is not None
            for line in p.tuning.notes()]
