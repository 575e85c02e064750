"""``uav-predict evaluate`` end to end, the shared scoring core, registry and Kalman fallback."""

from __future__ import annotations

import csv
import logging
from pathlib import Path

import numpy as np
import pytest

from uav_predict.cli import main
from uav_predict.data.windows import cut_windows
from uav_predict.errors import EvaluationError
from uav_predict.evaluation import evaluate_predictors, predict_windows
from uav_predict.metrics import CALIBRATION_LEVELS, METRIC_COLUMNS, score_predictions
from uav_predict.model import MdnLstm, ModelConfig
from uav_predict.predictors import registry
from uav_predict.predictors.fallback import FallbackPredictor
from uav_predict.predictors.kalman import KalmanCV
from uav_predict.predictors.last_point import LastPoint, LastPointConfig
from uav_predict.predictors.registry import build_predictor, default_model_dir, parse_names
from uav_predict.predictors.rnn_mdn import RnnMdnPredictor


def curved_track(frames: int, rng: np.random.Generator) -> np.ndarray:
    t = np.arange(frames, dtype=float)
    return np.stack([200 + 3 * t + 20 * np.sin(t / 15), 250 + 10 * np.cos(t / 9)], axis=1) \
        + rng.normal(scale=0.7, size=(frames, 2))


def write_txt(path: Path, centers: np.ndarray, absent: slice | None = None) -> None:
    """Anti-UAV txt boxes (10 x 6 px) around ``centers``; frames in ``absent`` are 0,0,0,0."""
    lines = [f'{u - 5:.2f},{v - 3:.2f},10,6' for u, v in centers]
    if absent is not None:
        for i in range(*absent.indices(len(lines))):
            lines[i] = '0,0,0,0'
    path.write_text('\n'.join(lines) + '\n')


@pytest.fixture
def annotations(tmp_path: Path) -> Path:
    rng = np.random.default_rng(0)
    folder = tmp_path / 'annotations'
    folder.mkdir()
    write_txt(folder / 'seq_a.txt', curved_track(120, rng), absent=slice(50, 55))
    write_txt(folder / 'seq_b.txt', curved_track(90, rng))
    return folder


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open() as handle:
        reader = csv.DictReader(handle)
        assert tuple(reader.fieldnames or ()) == METRIC_COLUMNS
        return list(reader)


def test_cli_scores_the_shipped_default_model_by_default(annotations: Path,
                                                         tmp_path: Path) -> None:
    assert default_model_dir() is not None
    out = tmp_path / 'out'
    assert main(['evaluate', '--annotations', str(annotations), '--out', str(out),
                 '--examples', '0', '--no-progress']) == 0
    models = ['rnn_mdn', 'rnn_mdn_raw', 'kalman_cv', 'kalman_cv_tuned', 'linear', 'last_point']
    assert [r['model'] for r in read_csv(out / 'metrics.csv')] == [
        m for m in models for _ in range(6)]


def test_cli_writes_csv_markdown_and_pngs(annotations: Path, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str],
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    # A package without a default model: rnn_mdn is skipped with a note, not an error.
    monkeypatch.setattr(registry, 'DEFAULT_MODEL_DIR', tmp_path / 'no_default_model')
    out = tmp_path / 'out'
    code = main(['evaluate', '--annotations', str(annotations), '--out', str(out),
                 '--examples', '2', '--no-progress'])
    assert code == 0
    rows = read_csv(out / 'metrics.csv')
    # rnn_mdn skipped: no model shipped
    models = ['kalman_cv', 'kalman_cv_tuned', 'linear', 'last_point']
    assert [r['model'] for r in rows] == [m for m in models for _ in range(6)]
    assert {(r['subset'], r['horizon']) for r in rows} == {
        (s, h) for s in ('all', 'clean') for h in ('8', '10', '12')}
    assert all(int(r['windows']) > 0 for r in rows)
    assert all(np.isfinite(float(r[c])) for r in rows for c in METRIC_COLUMNS[3:])
    markdown = (out / 'metrics.md').read_text()
    assert '| Kalman filter (CV) |' in markdown and 'FDE/px 8/12' in markdown
    assert 'rnn_mdn skipped' in markdown
    # the oracle is labelled as one, with the value it chose, in metrics.md and on stdout
    assert '| Kalman filter (CV), process noise tuned in hindsight (oracle) |' in markdown
    assert 'kalman_cv_tuned is an ORACLE (chosen in hindsight' in markdown
    assert '## Best classical predictor' in markdown
    printed = capsys.readouterr()
    assert 'kalman_cv_tuned is an ORACLE' in printed.out and 'accel_var' in printed.out
    pngs = sorted((out / 'examples').glob('*.png'))
    assert len(pngs) == 2
    assert all(p.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' for p in pngs)
    assert 'rnn_mdn skipped' in printed.err
    # The calibration curves: every model, subset, horizon and level, and their picture.
    with (out / 'calibration.csv').open(encoding='utf-8') as handle:
        curve = list(csv.DictReader(handle))
    assert len(curve) == len(models) * 6 * len(CALIBRATION_LEVELS)
    assert all(0.0 <= float(r['coverage']) <= 1.0 for r in curve)
    assert (out / 'calibration.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_csv_equals_the_shared_scoring_core(annotations: Path, tmp_path: Path) -> None:
    """The live path (score_predictions on collected predictions) gives the CLI's numbers."""
    out = tmp_path / 'out'
    assert main(['evaluate', '--annotations', str(annotations), '--out', str(out),
                 '--models', 'kalman_cv', '--examples', '0', '--no-progress']) == 0
    from uav_predict.data.annotations import read_annotations

    windows = cut_windows(read_annotations(annotations))
    kalman = KalmanCV()
    direct = score_predictions('kalman_cv', kalman.predict(windows.observed_px),
                               windows.future_px, windows.clean)
    for row, written in zip(direct, read_csv(out / 'metrics.csv'), strict=True):
        assert float(written['fde_mean']) == row.fde_mean  # full precision round trip
        assert float(written['nll_mean']) == row.nll_mean
        assert int(written['windows']) == row.windows


def test_zero_windows_is_an_error_not_a_table(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / 'short'
    folder.mkdir()
    write_txt(folder / 's.txt', curved_track(19, np.random.default_rng(1)))
    out = tmp_path / 'out'
    assert main(['evaluate', '--annotations', str(folder), '--out', str(out),
                 '--models', 'kalman_cv']) == 2
    assert 'no windows' in capsys.readouterr().err
    assert not (out / 'metrics.csv').exists()
    with pytest.raises(EvaluationError, match='no windows'):
        evaluate_predictors([KalmanCV()], cut_windows([np.zeros((5, 2))]))


@pytest.mark.parametrize(('argv', 'words'), [
    (['--models', 'kalman_cv,bogus'], 'unknown predictor'),
    (['--stride', '0'], 'stride'),
    (['--clean-threshold', 'nan'], 'clean_threshold_px'),
    (['--model', 'MISSING'], 'no_model does not exist'),
    (['--model', 'CORRUPT'], 'truncated, corrupt or not a safe torch file'),
    (['--hdr-samples', '5'], '--hdr-samples=5 is invalid'),
])
def test_bad_arguments_give_one_clear_line(annotations: Path, tmp_path: Path, argv: list[str],
                                           words: str,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / 'corrupt.pt').write_bytes(b'not a checkpoint')
    argv = [a.replace('MISSING', str(tmp_path / 'no_model'))
            .replace('CORRUPT', str(tmp_path / 'corrupt.pt')) for a in argv]
    code = main(['evaluate', '--annotations', str(annotations), '--out',
                 str(tmp_path / 'out'), '--no-progress', *argv])
    assert code == 2
    assert words in capsys.readouterr().err


def test_malformed_annotations_fail_cleanly(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / 'bad.txt'
    bad.write_text('1,2,3,4\n1,2,3\n')
    assert main(['evaluate', '--annotations', str(bad), '--out', str(tmp_path / 'o')]) == 2
    assert 'line 2' in capsys.readouterr().err


def test_synthetic_dataset_is_scored_the_same_way(tmp_path: Path) -> None:
    from uav_common.sensors import ANTI_UAV_IR_INTRINSICS
    from uav_synth.dataset import TrajectoryRecord, write_dataset

    rng = np.random.default_rng(4)
    records = []
    for index in range(3):
        T = 60
        track = curved_track(T, rng)
        records.append(TrajectoryRecord(
            index=index, seed=4, fps=25.0, stamps_s=np.arange(T) / 25.0, track_uv=track,
            intrinsics=ANTI_UAV_IR_INTRINSICS, camera_position_world=np.zeros((T, 3)),
            camera_rotation_world_from_camera=np.broadcast_to(np.eye(3), (T, 3, 3)).copy(),
            points_world=np.ones((T, 3)), yaw_rad=np.zeros(T),
            waypoints_world=np.array([[0.0, 0, 0], [1, 1, 1]]),
            segment_times_s=np.array([2.4])))
    dataset = tmp_path / 'synthetic'
    write_dataset(dataset, records, {'note': 'test'})
    out = tmp_path / 'out'
    assert main(['evaluate', '--annotations', str(dataset), '--out', str(out),
                 '--models', 'kalman_cv,last_point', '--examples', '1', '--no-progress']) == 0
    rows = read_csv(out / 'metrics.csv')
    assert int(rows[0]['windows']) == 3 * 9  # 60 frames: starts 0, 5, ..., 40
    assert 'synthetic dataset' in (out / 'metrics.md').read_text()


def untrained_rnn(tmp_path: Path) -> Path:
    """A real (untrained) RNN-MDN checkpoint folder."""
    import torch

    from uav_predict.checkpoint import save_checkpoint

    torch.manual_seed(0)
    folder = tmp_path / 'model'
    save_checkpoint(folder / 'model.pt', MdnLstm(ModelConfig()))
    return folder


def test_rnn_mdn_from_a_model_folder(annotations: Path, tmp_path: Path) -> None:
    model = untrained_rnn(tmp_path)
    out = tmp_path / 'out'
    assert main(['evaluate', '--annotations', str(annotations), '--out', str(out), '--model',
                 str(model), '--examples', '1', '--no-progress']) == 0
    rows = read_csv(out / 'metrics.csv')
    assert rows[0]['model'] == 'rnn_mdn'
    assert all(np.isfinite(float(r['nll_mean'])) for r in rows)
    # more Monte-Carlo draws for the mixture's HDR: the same FDE, HDR figures of the same model
    more = tmp_path / 'more'
    assert main(['evaluate', '--annotations', str(annotations), '--out', str(more), '--model',
                 str(model), '--models', 'rnn_mdn', '--examples', '0', '--no-progress',
                 '--hdr-samples', '2000']) == 0
    finer = read_csv(more / 'metrics.csv')
    coarse = [r for r in rows if r['model'] == 'rnn_mdn']
    assert [r['fde_mean'] for r in finer] == [r['fde_mean'] for r in coarse]
    assert all(abs(float(a['hdr_coverage_2sigma']) - float(b['hdr_coverage_2sigma'])) < 0.1
               for a, b in zip(finer, coarse, strict=True))
    with pytest.raises(EvaluationError, match='hdr_samples'):
        score_predictions('m', KalmanCV().predict(np.zeros((2, 8, 2))), np.zeros((2, 12, 2)),
                          np.ones(2, bool), hdr_samples=3)


def test_predict_windows_batches_equal_one_call() -> None:
    rng = np.random.default_rng(8)
    observed = np.cumsum(rng.normal(size=(50, 8, 2)), axis=1)
    whole, batched = KalmanCV().predict(observed), predict_windows(KalmanCV(), observed,
                                                                   batch_size=7)
    np.testing.assert_allclose(batched.mean_px, whole.mean_px)
    np.testing.assert_allclose(batched.cov_px2, whole.cov_px2)


def test_registry_names() -> None:
    assert parse_names('kalman_cv, linear,kalman_cv') == ['kalman_cv', 'linear']
    assert build_predictor('linear_last2', horizon=5).horizon == 5
    with pytest.raises(EvaluationError, match='unknown'):
        build_predictor('nope')


def test_fallback_on_corrupt_checkpoint_logs_once(tmp_path: Path,
                                                  caplog: pytest.LogCaptureFixture) -> None:
    folder = tmp_path / 'broken'
    folder.mkdir()
    (folder / 'model.pt').write_bytes(b'not a checkpoint')
    caplog.set_level(logging.WARNING, logger='uav_predict.predictors.fallback')
    predictor = FallbackPredictor.from_model_dir(folder)
    assert predictor.using_fallback and predictor.name == 'kalman_cv'
    observed = np.cumsum(np.ones((3, 8, 2)), axis=1)
    for _ in range(3):
        pred = predictor.predict(observed)
    np.testing.assert_allclose(pred.mean_px, KalmanCV().predict(observed).mean_px)
    messages = [r.getMessage() for r in caplog.records]
    assert len(messages) == 1 and str(folder) in messages[0]
    assert FallbackPredictor.from_model_dir(None).using_fallback


def test_fallback_for_short_tracks_and_primary_otherwise(tmp_path: Path,
                                                         caplog: pytest.LogCaptureFixture
                                                         ) -> None:
    caplog.set_level(logging.WARNING, logger='uav_predict.predictors.fallback')
    predictor = FallbackPredictor.from_model_dir(untrained_rnn(tmp_path))
    assert isinstance(predictor.primary, RnnMdnPredictor) and predictor.name == 'rnn_mdn'
    rng = np.random.default_rng(9)
    long = np.cumsum(rng.normal(size=(4, 8, 2)), axis=1) + 100
    short = long[:, :3]
    np.testing.assert_allclose(predictor.predict(long).mean_px,
                               predictor.primary.predict(long).mean_px)
    np.testing.assert_allclose(predictor.predict(short).mean_px,
                               KalmanCV().predict(short).mean_px)
    predictor.predict(short)
    assert len(caplog.records) == 1 and 'needs 8' in caplog.records[0].getMessage()
    with pytest.raises(ValueError, match='predicts'):
        FallbackPredictor(predictor.primary, LastPoint(LastPointConfig(horizon=5)))


def test_asking_for_rnn_mdn_without_any_model_is_one_clear_error(
        annotations: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(registry, 'DEFAULT_MODEL_DIR', tmp_path / 'no_default_model')
    assert main(['evaluate', '--annotations', str(annotations), '--out', str(tmp_path / 'out'),
                 '--no-progress', '--models', 'rnn_mdn']) == 2
    assert 'needs a trained model' in capsys.readouterr().err
    assert not (tmp_path / 'out' / 'metrics.csv').exists()


def test_a_predictor_without_the_frames_argument_still_evaluates(annotations: Path) -> None:
    """Only models that use the image position get the image frames; a predictor written for
    ``predict(observed)`` alone is scored as before."""
    from uav_predict.data.annotations import read_annotations
    from uav_predict.data.windows import cut_windows
    from uav_predict.evaluation import evaluate_predictors
    from uav_predict.predictors.base import Prediction

    class LastPointOnly:
        name, min_observations, horizon = 'last_only', 1, 12

        def predict(self, observed_px: np.ndarray) -> Prediction:
            B = observed_px.shape[0]
            return Prediction.gaussian(np.repeat(observed_px[:, -1:], 12, axis=1),
                                       np.tile(np.eye(2), (B, 12, 1, 1)))

    windows = cut_windows(read_annotations(annotations))
    assert windows.frames() is not None
    rows = evaluate_predictors([LastPointOnly()], windows)
    assert {r.model for r in rows} == {'last_only'} and len(rows) == 6
