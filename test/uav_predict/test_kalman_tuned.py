"""The oracle ``kalman_cv_tuned`` (process noise chosen in hindsight) and the best-classical
table of metrics.md."""

from __future__ import annotations

import numpy as np
import pytest

from uav_predict.classical_bar import best_classical, best_classical_markdown
from uav_predict.data.windows import Windows, cut_windows
from uav_predict.errors import EvaluationError
from uav_predict.evaluation import DEFAULT_MODELS, evaluate_predictors
from uav_predict.evaluation_figures import metrics_markdown
from uav_predict.metrics import MetricRow, score_predictions
from uav_predict.predictors.kalman import KalmanConfig, KalmanCV
from uav_predict.predictors.kalman_tuned import ACCEL_VAR_GRID, HindsightKalmanCV, tune
from uav_predict.predictors.registry import build_predictor, parse_names

CLASSICAL = ('kalman_cv', 'kalman_cv_tuned', 'linear', 'last_point')


def manoeuvring_windows(seed: int = 0) -> Windows:
    """Tracks that turn and change speed, with label noise and a few one-frame glitches (so
    some windows are not clean): an interior process noise wins."""
    rng = np.random.default_rng(seed)
    tracks = []
    for _ in range(6):
        accel = rng.normal(scale=0.4, size=(300, 2))
        velocity = np.cumsum(accel, axis=0) * 0.3 + rng.normal(scale=2, size=2)
        track = 200 + np.cumsum(velocity, axis=0) + rng.normal(scale=1.0, size=(300, 2))
        track[rng.choice(300, size=3, replace=False)] += 40.0
        tracks.append(track)
    return cut_windows(tracks)


def mean_fde(prediction_point: np.ndarray, windows: Windows, horizon: int) -> float:
    return float(np.linalg.norm(prediction_point[:, horizon - 1]
                                - windows.future_px[:, horizon - 1], axis=1).mean())


def test_the_chosen_process_noise_is_the_grid_value_with_the_lowest_fde() -> None:
    windows = manoeuvring_windows()
    fde = [mean_fde(KalmanCV(KalmanConfig(accel_var=q)).predict(windows.observed_px)
                    .point_px(), windows, 12) for q in ACCEL_VAR_GRID]
    tuning = tune(windows.observed_px, windows.future_px, 12, clean=windows.clean)
    assert tuning.accel_var == ACCEL_VAR_GRID[int(np.argmin(fde))]
    np.testing.assert_allclose(tuning.fde_px, fde, rtol=1e-12)
    assert tuning.windows == len(windows)
    # the choice is not at the edge of the grid here, and the grid holds the paper's 0.5
    assert ACCEL_VAR_GRID[0] < tuning.accel_var < ACCEL_VAR_GRID[-1]
    assert 0.5 in ACCEL_VAR_GRID and min(ACCEL_VAR_GRID) == 0.01 and max(ACCEL_VAR_GRID) == 10
    # the clean curve is reported, not used
    clean = windows.clean
    assert clean.any() and not clean.all()
    np.testing.assert_allclose(tuning.clean_fde_px, [
        mean_fde(KalmanCV(KalmanConfig(accel_var=q)).predict(windows.observed_px[clean])
                 .point_px(), windows.select(clean), 12) for q in ACCEL_VAR_GRID], rtol=1e-12)


def test_the_oracle_row_equals_the_filter_with_the_chosen_value() -> None:
    windows = manoeuvring_windows(1)
    oracle = build_predictor('kalman_cv_tuned')
    assert isinstance(oracle, HindsightKalmanCV)
    rows = evaluate_predictors([oracle, build_predictor('kalman_cv')], windows)
    assert oracle.tuning is not None
    chosen = oracle.tuning.accel_var
    assert chosen != 0.5  # the test means something: the oracle moved off the paper's value
    direct = score_predictions('kalman_cv_tuned', KalmanCV(KalmanConfig(accel_var=chosen))
                               .predict(windows.observed_px), windows.future_px, windows.clean,
                               keys=windows.keys())
    assert rows[:len(direct)] == direct
    by_key = {(r.model, r.subset, r.horizon): r.fde_mean for r in rows}
    # on its own criterion the oracle is never worse than the paper's filter
    assert by_key['kalman_cv_tuned', 'all', 12] <= by_key['kalman_cv', 'all', 12]


def test_an_untuned_oracle_refuses_to_predict() -> None:
    with pytest.raises(EvaluationError, match='oracle'):
        HindsightKalmanCV().predict(np.zeros((1, 8, 2)))


def test_the_oracle_is_a_default_row_beside_the_filter_and_known_by_name() -> None:
    assert DEFAULT_MODELS.index('kalman_cv_tuned') == DEFAULT_MODELS.index('kalman_cv') + 1
    assert {'linear', 'last_point'} <= set(DEFAULT_MODELS)
    assert parse_names('kalman_cv_tuned') == ['kalman_cv_tuned']


def classical_rows(tracks: list[np.ndarray]) -> list[MetricRow]:
    return evaluate_predictors([build_predictor(n) for n in CLASSICAL], cut_windows(tracks))


def test_last_point_is_the_best_classical_predictor_of_static_targets() -> None:
    rng = np.random.default_rng(2)
    tracks = [np.array([300.0, 200.0]) + rng.normal(scale=2.0, size=(200, 2))
              for _ in range(3)]
    bars = best_classical(classical_rows(tracks))
    assert [(b.subset, b.horizon) for b in bars] == [
        (s, h) for s in ('all', 'clean') for h in (8, 10, 12)]
    assert {b.model for b in bars} == {'last_point'}


def test_a_filter_or_the_line_wins_on_straight_noisy_motion() -> None:
    rng = np.random.default_rng(3)
    t = np.arange(200.0)[:, None]
    tracks = [np.array([100.0, 80.0]) + t * rng.uniform(1, 3, size=2)
              + rng.normal(scale=1.0, size=(200, 2)) for _ in range(3)]
    rows = classical_rows(tracks)
    fde = {(r.model, r.subset, r.horizon): r.fde_mean for r in rows}
    for bar in best_classical(rows):
        assert bar.model != 'last_point'
        assert bar.fde_px == min(fde[m, bar.subset, bar.horizon] for m in CLASSICAL)


def row(model: str, subset: str, horizon: int, fde: float, windows: int = 50) -> MetricRow:
    return MetricRow(model, subset, horizon, fde, 1.0, fde, fde, 3.0, 0.7, 0.95, 0.7, 0.95,
                     windows)


def test_the_table_names_the_best_and_the_models_ratio_to_it() -> None:
    rows = [row('rnn_mdn', 'all', 12, 42.0), row('kalman_cv', 'all', 12, 50.0),
            row('kalman_cv_tuned', 'all', 12, 48.0), row('last_point', 'all', 12, 35.0),
            row('rnn_mdn', 'clean', 12, 19.0, 30), row('kalman_cv', 'clean', 12, 21.0, 30),
            row('kalman_cv_tuned', 'clean', 12, 20.0, 30),
            row('last_point', 'clean', 12, 23.0, 30)]
    bars = best_classical(rows)
    assert [(b.subset, b.model) for b in bars] == [('all', 'last_point'),
                                                   ('clean', 'kalman_cv_tuned')]
    assert dict(bars[0].ratios) == {'rnn_mdn': pytest.approx(1.2)}
    assert dict(bars[1].ratios) == {'rnn_mdn': pytest.approx(0.95)}
    markdown = metrics_markdown(rows)
    assert '## Best classical predictor' in markdown
    assert '| all | 12 | last_point | 35.000 | 1.200 |' in markdown
    assert '| clean | 12 | kalman_cv_tuned (oracle) | 20.000 | 0.950 |' in markdown
    assert 'oracle: its process noise was chosen in hindsight' in markdown
    # a tie goes to the paper's filter, the first classical name
    tie = [row('kalman_cv', 'all', 12, 30.0), row('kalman_cv_tuned', 'all', 12, 30.0)]
    assert best_classical(tie)[0].model == 'kalman_cv'
    # one model alone, or no classical one: no table
    assert best_classical_markdown(rows[:1]) == []
    assert best_classical_markdown([row('kalman_cv', 'all', 12, 3.0)]) == []
