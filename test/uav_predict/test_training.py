"""Tests of training: windows, split, learning, resume, reproducibility, outputs, CLI errors."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from paper_recipe import PAPER_MODEL, PAPER_TRAIN, paper_augment

from uav_common.configuration import to_mapping
from uav_common.errors import ConfigError
from uav_predict.checkpoint import read_checkpoint
from uav_predict.cli import main
from uav_predict.data.augment import AugmentConfig
from uav_predict.data.windows import cut_training_windows
from uav_predict.errors import UavPredictError
from uav_predict.model import ModelConfig
from uav_predict.predictors.rnn_mdn import EnsemblePredictor, RnnMdnPredictor, load_predictor
from uav_predict.training.config import RunConfig, TrainConfig
from uav_predict.training.ensemble import train_ensemble
from uav_predict.training.loop import split_tracks, train

# Small and quick: a few seconds per run on one thread (the paper's K = 1 and augmentation).
TINY = RunConfig(model=ModelConfig(embedding_size=32, hidden_size=32, head_size=32,
                                   **PAPER_MODEL),
                 augment=paper_augment(noise_sigma_px=(0.5, 0.5), interpolation_fraction=0.0,
                                       jump_fraction=0.0),
                 train=TrainConfig(epochs=4, batch_size=128, stride=3, num_threads=1,
                                   validation_fraction=0.2,
                                   patience=PAPER_TRAIN['patience']))


def cv_tracks(rng: np.random.Generator, count: int, length: int = 50) -> list[np.ndarray]:
    """Constant-velocity tracks with speeds of 1-8 px/frame and 0.3 px label noise."""
    tracks = []
    for _ in range(count):
        speed = rng.uniform(1.0, 8.0)
        angle = rng.uniform(0, 2 * np.pi)
        velocity = speed * np.array([np.cos(angle), np.sin(angle)])
        t = np.arange(length)[:, None]
        start = rng.uniform(200, 800, 2)
        tracks.append(start + velocity * t + rng.normal(0, 0.3, (length, 2)))
    return tracks


def learning(history: list[dict[str, float]]) -> list[dict[str, float]]:
    """The history without its wall-clock column."""
    return [{k: v for k, v in row.items() if k != 'windows_per_s'} for row in history]


def with_train(config: RunConfig, **changes: object) -> RunConfig:
    return dataclasses.replace(config, train=dataclasses.replace(config.train, **changes))


def test_cut_training_windows_content_and_stride() -> None:
    track = np.stack([np.arange(30.0), -np.arange(30.0)], axis=1)
    windows = cut_training_windows([track, track[:19], track[:20]], observed=8, horizon=12,
                                   stride=5)
    # 30 points: starts 0, 5, 10; 19 points: none; 20 points: start 0.
    np.testing.assert_array_equal(windows.track, [0, 0, 0, 2])
    np.testing.assert_array_equal(windows.observed_px[1, :, 0], np.arange(5, 13))
    np.testing.assert_array_equal(windows.future_px[2, :, 0], np.arange(18, 30))
    with pytest.raises(UavPredictError, match='track 1 has non-finite'):
        cut_training_windows([track, np.full((25, 2), np.nan)], 8, 12, 1)
    with pytest.raises(UavPredictError, match=r'track 0 must have shape \[T, 2\]'):
        cut_training_windows([np.zeros((25, 3))], 8, 12, 1)


def test_split_is_by_track() -> None:
    is_val = split_tracks(50, 0.2, np.random.default_rng(0))
    assert is_val.sum() == 10
    with pytest.raises(UavPredictError, match='at least 2 usable tracks'):
        split_tracks(1, 0.2, np.random.default_rng(0))


def gaussian_nll_px(predictor: RnnMdnPredictor, tracks: list[np.ndarray]) -> tuple[float, float]:
    """Mean pixel NLL over all future points and mean FDE at step 12 on fresh windows."""
    windows = cut_training_windows(tracks, 8, 12, 4)
    prediction = predictor.predict(windows.observed_px)
    mean, cov = prediction.mean_px[:, :, 0], prediction.cov_px2[:, :, 0]
    diff = windows.future_px - mean
    mahalanobis = np.einsum('bni,bni->bn', diff, np.linalg.solve(cov, diff[..., None])[..., 0])
    nll = 0.5 * mahalanobis + 0.5 * np.log(np.linalg.det(2 * np.pi * cov))
    fde = np.linalg.norm(diff[:, -1], axis=-1)
    return float(nll.mean()), float(fde.mean())


def test_training_lowers_nll_and_beats_last_point(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    result = train(cv_tracks(rng, 60), TINY, tmp_path / 'run', progress=False)
    fresh = cv_tracks(rng, 30)
    torch.manual_seed(TINY.train.seed)
    from uav_predict.model import MdnLstm

    untrained_nll, _ = gaussian_nll_px(RnnMdnPredictor(MdnLstm(TINY.model)), fresh)
    trained_nll, trained_fde = gaussian_nll_px(load_predictor(tmp_path / 'run'), fresh)
    assert trained_nll < untrained_nll - 0.5
    windows = cut_training_windows(fresh, 8, 12, 4)
    last_point_fde = np.linalg.norm(windows.future_px[:, -1] - windows.observed_px[:, -1],
                                    axis=-1).mean()
    assert trained_fde < 0.5 * last_point_fde
    assert result.best_val_nll < result.history[0]['val_nll'] - 0.5


def test_outputs_written(tmp_path: Path) -> None:
    out = tmp_path / 'run'
    result = train(cv_tracks(np.random.default_rng(1), 20), with_train(TINY, epochs=2), out,
                   progress=False, data_path='/data/synth', command_line='uav-predict train x')
    assert {p.name for p in out.iterdir()} == {'model.pt', 'last.pt', 'config.yaml',
                                              'history.csv', 'training_curve.png'}
    document = yaml.safe_load((out / 'config.yaml').read_text())
    assert document['command'] == 'uav-predict train x'
    assert document['data'] == 'synth'  # absolute, outside the working folder: its name
    assert document['seed'] == 0
    assert document['model']['hidden_size'] == 32
    assert RunConfig(**{k: type(getattr(TINY, k))(**{
        f: tuple(v) if isinstance(v, list) else v for f, v in document[k].items()})
        for k in ('model', 'augment', 'train')}) == with_train(TINY, epochs=2)
    with (out / 'history.csv').open() as handle:
        rows = list(csv.DictReader(handle))
    assert [int(r['epoch']) for r in rows] == [1, 2]
    assert float(rows[1]['learning_rate']) == pytest.approx(0.01 * 0.95)
    assert (out / 'training_curve.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert read_checkpoint(out / 'model.pt')['epoch'] == result.best_epoch


def assert_resume_equals_uninterrupted_run(tracks: list[np.ndarray], config: RunConfig,
                                           folder: Path, epochs: int, stop: int) -> None:
    """A run of ``epochs`` equals one stopped after ``stop`` and resumed: history, weights."""
    full = train(tracks, with_train(config, epochs=epochs), folder / 'full', progress=False)
    train(tracks, with_train(config, epochs=stop), folder / 'part', progress=False)
    resumed = train(tracks, with_train(config, epochs=epochs), folder / 'part', resume=True,
                    progress=False)
    assert learning(resumed.history) == learning(full.history)
    a = read_checkpoint(folder / 'full' / 'last.pt')['state_dict']
    b = read_checkpoint(folder / 'part' / 'last.pt')['state_dict']
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_resume_equals_uninterrupted_run(tmp_path: Path) -> None:
    config = dataclasses.replace(TINY, augment=AugmentConfig())  # every augmentation on
    assert_resume_equals_uninterrupted_run(cv_tracks(np.random.default_rng(2), 20), config,
                                           tmp_path, epochs=4, stop=2)


def test_same_seed_same_model_other_seed_other_model(tmp_path: Path) -> None:
    tracks = cv_tracks(np.random.default_rng(3), 15)
    config = with_train(TINY, epochs=2)
    runs = [learning(train(tracks, c, tmp_path / name, progress=False).history) for name, c in
            (('a', config), ('b', config), ('c', with_train(config, seed=1)))]
    weights = [read_checkpoint(tmp_path / n / 'last.pt')['state_dict'] for n in 'abc']
    assert runs[0] == runs[1]
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    assert not torch.equal(weights[0]['head.2.weight'], weights[2]['head.2.weight'])


def test_existing_run_and_changed_config_on_resume(tmp_path: Path) -> None:
    tracks = cv_tracks(np.random.default_rng(4), 12)
    config = with_train(TINY, epochs=1)
    train(tracks, config, tmp_path / 'run', progress=False)
    with pytest.raises(UavPredictError, match='already holds a training run'):
        train(tracks, config, tmp_path / 'run', progress=False)
    with pytest.raises(ConfigError, match=r'train\.batch_size'):
        train(tracks, with_train(config, batch_size=64, epochs=2), tmp_path / 'run',
              resume=True, progress=False)
    with pytest.raises(ConfigError, match='training tracks differ'):
        train(tracks[:-1], with_train(config, epochs=2), tmp_path / 'run', resume=True,
              progress=False)


def test_early_stopping_on_unlearnable_data(tmp_path: Path) -> None:
    # Pure noise: validation NLL cannot keep improving, so patience 1 ends the run early.
    rng = np.random.default_rng(5)
    tracks = [rng.normal(500, 5, (30, 2)) for _ in range(10)]
    result = train(tracks, with_train(TINY, epochs=40, patience=1), tmp_path / 'run',
                   progress=False)
    assert result.stopped_early
    assert len(result.history) < 40
    assert result.best_epoch == len(result.history) - 1


def test_mixture_model_trains_and_predicts(tmp_path: Path) -> None:
    config = dataclasses.replace(with_train(TINY, epochs=1), model=dataclasses.replace(
        TINY.model, components=3))
    train(cv_tracks(np.random.default_rng(6), 12), config, tmp_path / 'run', progress=False)
    prediction = load_predictor(tmp_path / 'run').predict(cv_tracks(np.random.default_rng(7),
                                                                    1)[0][None, :8])
    assert prediction.components == 3
    np.testing.assert_allclose(prediction.weight.sum(-1), 1.0, rtol=1e-6)


def test_cli_reports_bad_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / 'bad.yaml'
    bad.write_text('train:\n  learning_rat: 0.1\n')
    code = main(['train', '--data', str(tmp_path), '--out', str(tmp_path / 'm'),
                 '--config', str(bad)])
    assert code == 2
    assert 'learning_rat' in capsys.readouterr().err
    code = main(['train', '--data', str(tmp_path), '--out', str(tmp_path / 'm'),
                 '--epochs', '0'])
    assert code == 2
    assert 'epochs=0' in capsys.readouterr().err


def write_synthetic_dataset(path: Path, count: int = 16, frames: int = 60) -> Path:
    """A real uav_synth dataset of constructed curved tracks (no generator needed)."""
    from uav_synth.camera import PAPER_INTRINSICS
    from uav_synth.dataset import TrajectoryRecord, write_dataset

    rng = np.random.default_rng(0)
    records = []
    for index in range(count):
        heading = rng.uniform(-np.pi, np.pi) + rng.uniform(-0.05, 0.05) * np.arange(frames)
        steps = rng.uniform(1.0, 6.0) * np.stack([np.cos(heading), np.sin(heading)], axis=1)
        track = np.array([588.0, 320.0]) + np.cumsum(steps, axis=0)
        records.append(TrajectoryRecord(
            index=index, seed=0, fps=25.0, stamps_s=np.arange(frames) / 25.0, track_uv=track,
            intrinsics=PAPER_INTRINSICS, camera_position_world=np.zeros((frames, 3)),
            camera_rotation_world_from_camera=np.repeat(np.eye(3)[None], frames, axis=0),
            points_world=np.ones((frames, 3)), yaw_rad=np.zeros(frames),
            waypoints_world=np.ones((2, 3)), segment_times_s=np.ones(1)))
    return write_dataset(path, records, {'constructed': True})


def stop_line_tracks(rng: np.random.Generator, count: int, centre_u: float,
                     length: int = 50) -> list[np.ndarray]:
    """Tracks moving right at 3-8 px/frame that stop dead at ``u = centre_u`` (a camera that
    holds the target once it reaches the image centre): from the observed motion alone the
    stop cannot be foreseen, from the image position it can."""
    tracks = []
    for _ in range(count):
        speed, start = rng.uniform(3.0, 8.0), rng.uniform(centre_u - 300.0, centre_u - 60.0)
        u = np.minimum(start + speed * np.arange(length), centre_u)
        v = rng.uniform(100.0, 500.0) + 0.5 * speed * np.arange(length)
        tracks.append(np.stack([u, v], axis=1) + rng.normal(0.0, 0.2, (length, 2)))
    return tracks


@pytest.mark.slow
def test_position_input_learns_where_tracks_stop(tmp_path: Path) -> None:
    from uav_predict.predictors.base import ImageFrames
    from uav_predict.predictors.kalman import KalmanCV

    rng = np.random.default_rng(11)
    centre = np.array([600.0, 320.0])
    tracks = stop_line_tracks(rng, 200, centre[0])
    frames = ImageFrames(np.repeat(centre[None], 200, axis=0), np.full(200, 1200.0))
    config = with_train(TINY, epochs=30)
    config = dataclasses.replace(config, model=dataclasses.replace(config.model,
                                                                   position_input=True))
    with pytest.raises(UavPredictError, match='position_input needs the image frame'):
        train(tracks, config, tmp_path / 'refused', progress=False)
    train(tracks, config, tmp_path / 'position', frames=frames, progress=False)
    fresh = cut_training_windows(stop_line_tracks(rng, 40, centre[0]), 8, 12, 2)
    # Windows that are still moving and whose constant-velocity future crosses the line.
    speed = fresh.observed_px[:, -1, 0] - fresh.observed_px[:, -2, 0]
    stops = (speed > 1.0) & (fresh.observed_px[:, -1, 0] + 12 * speed > centre[0] + 20.0)
    assert stops.sum() > 50
    window_frames = ImageFrames(np.repeat(centre[None], len(fresh), axis=0),
                                np.full(len(fresh), 1200.0))
    errors = {}
    for name, predictor in (('position', load_predictor(tmp_path / 'position')),
                            ('kalman_cv', KalmanCV())):
        point = predictor.predict(fresh.observed_px, window_frames).point_px()[:, -1]
        errors[name] = np.linalg.norm(point - fresh.future_px[:, -1], axis=-1)[stops].mean()
    assert errors['position'] < 0.7 * errors['kalman_cv'], errors


def tiny_config_file(folder: Path) -> Path:
    """A training config YAML for a 16-wide network, for CLI tests."""
    path = folder / 'tiny.yaml'
    path.write_text(yaml.safe_dump({'model': {'hidden_size': 16, 'embedding_size': 16,
                                              'head_size': 16},
                                    'train': {'batch_size': 128, 'stride': 4}}))
    return path


def test_cli_trains_on_a_dataset_and_resumes(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    data, config = write_synthetic_dataset(tmp_path / 'synth'), tiny_config_file(tmp_path)
    out = tmp_path / 'model'
    assert main(['train', '--data', str(data), '--out', str(out), '--config', str(config),
                 '--epochs', '1', '--seed', '3']) == 0
    assert 'best validation NLL' in capsys.readouterr().out
    document = yaml.safe_load((out / 'config.yaml').read_text())
    # tmp_path is outside the working folder: only the names are recorded (no machine paths).
    assert document['command'].startswith(
        f'uav-predict train --data {data.name} --out {out.name} --config {config.name} '
        '--seed 3 --epochs 1')
    assert document['seed'] == 3 and document['data'] == data.name
    assert main(['train', '--data', str(data), '--out', str(out), '--epochs', '2',
                 '--resume']) == 0
    history = read_checkpoint(out / 'last.pt')['history']
    assert [row['epoch'] for row in history] == [1, 2]
    document = yaml.safe_load((out / 'config.yaml').read_text())
    assert document['train']['epochs'] == 2 and len(document['resumed_by']) == 1
    assert load_predictor(out).config.hidden_size == 16
    # Without --resume an existing run is refused, with a one-line error.
    assert main(['train', '--data', str(data), '--out', str(out), '--epochs', '1']) == 2
    assert 'already holds a training run' in capsys.readouterr().err


def same_weights(a: Path, b: Path) -> bool:
    """True if two runs' ``last.pt`` hold bit-identical weights."""
    first, second = (read_checkpoint(p / 'last.pt')['state_dict'] for p in (a, b))
    return first.keys() == second.keys() and all(torch.equal(first[k], second[k])
                                                  for k in first)


@pytest.mark.slow
def test_ensemble_members_are_the_single_seed_runs_in_parallel(tmp_path: Path) -> None:
    tracks = cv_tracks(np.random.default_rng(6), 15)
    config = with_train(TINY, epochs=2)
    results = train_ensemble(tracks, config, tmp_path / 'ens', [2, 0], workers=2,
                             progress=False)
    assert [r.out_dir.name for r in results] == ['seed2', 'seed0']
    assert yaml.safe_load((tmp_path / 'ens' / 'ensemble.yaml').read_text()) == {
        'members': ['seed2', 'seed0']}
    single = train(tracks, with_train(config, seed=2), tmp_path / 'single', progress=False)
    assert learning(results[0].history) == learning(single.history)
    assert same_weights(tmp_path / 'ens' / 'seed2', tmp_path / 'single')
    assert not same_weights(tmp_path / 'ens' / 'seed2', tmp_path / 'ens' / 'seed0')
    assert yaml.safe_load((tmp_path / 'ens' / 'seed0' / 'config.yaml').read_text())['seed'] == 0
    predictor = load_predictor(tmp_path / 'ens')
    assert isinstance(predictor, EnsemblePredictor) and len(predictor.members) == 2


def test_ensemble_refuses_existing_runs_resumes_and_validates(tmp_path: Path) -> None:
    tracks = cv_tracks(np.random.default_rng(7), 12)
    config = with_train(TINY, epochs=1)
    out = tmp_path / 'ens'
    train_ensemble(tracks, config, out, [0, 1], progress=False)
    with pytest.raises(UavPredictError, match='already holds an ensemble'):
        train_ensemble(tracks, config, out, [0, 1], progress=False)
    # Resume: seed0 continues from its last.pt, seed3 (new) starts, and ensemble.yaml is
    # replaced whole at the end.
    results = train_ensemble(tracks, with_train(config, epochs=2), out, [0, 3], resume=True,
                             progress=False)
    assert [len(r.history) for r in results] == [2, 2]
    uninterrupted = train(tracks, with_train(config, epochs=2), tmp_path / 'ref',
                          progress=False)
    assert learning(results[0].history) == learning(uninterrupted.history)
    assert yaml.safe_load((out / 'ensemble.yaml').read_text()) == {'members': ['seed0', 'seed3']}
    for seeds, workers in (([], 1), ([1, 1], 1), ([-1], 1), ([0], 0)):
        with pytest.raises(ConfigError, match=r'seeds|workers'):
            train_ensemble(tracks, config, tmp_path / 'bad', seeds, workers=workers,
                           progress=False)


@pytest.mark.slow
def test_failed_member_is_named_and_no_ensemble_file_is_written(tmp_path: Path) -> None:
    tracks = cv_tracks(np.random.default_rng(8), 12)
    config = with_train(TINY, epochs=1)
    out = tmp_path / 'ens'
    (out / 'seed1').mkdir(parents=True)
    (out / 'seed1' / 'last.pt').write_bytes(b'not a checkpoint')
    with pytest.raises(UavPredictError, match=r'member seed1 failed: .*seed1'):
        train_ensemble(tracks, config, out, [0, 1], workers=2, resume=True, progress=False)
    assert not (out / 'ensemble.yaml').exists()
    assert (out / 'seed0' / 'model.pt').is_file()  # the healthy member finished
    # One after another, the same failure is named the same way.
    with pytest.raises(UavPredictError, match=r'member seed1 failed: .*seed1'):
        train_ensemble(tracks, config, out, [0, 1], resume=True, progress=False)
    assert not (out / 'ensemble.yaml').exists()


@pytest.mark.slow
def test_cli_trains_an_ensemble(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data, config = write_synthetic_dataset(tmp_path / 'synth'), tiny_config_file(tmp_path)
    out = tmp_path / 'model'
    assert main(['train', '--data', str(data), '--out', str(out), '--config', str(config),
                 '--epochs', '1', '--seeds', '4,5', '--workers', '2']) == 0
    printed = capsys.readouterr().out
    assert 'seed4: best validation NLL' in printed and 'ensemble of 2 members' in printed
    document = yaml.safe_load((out / 'seed5' / 'config.yaml').read_text())
    assert document['seed'] == 5
    assert '--seeds 4,5 --workers 2 --epochs 1' in document['command']
    assert isinstance(load_predictor(out), EnsemblePredictor)
    # Resume without --config takes the members' stored config.
    assert main(['train', '--data', str(data), '--out', str(out), '--epochs', '2',
                 '--seeds', '4,5', '--resume']) == 0
    assert len(read_checkpoint(out / 'seed4' / 'last.pt')['history']) == 2
    assert main(['train', '--data', str(data), '--out', str(tmp_path / 'x'), '--epochs', '1',
                 '--workers', '2']) == 2
    assert '--workers 2 needs --seeds' in capsys.readouterr().err
    assert main(['train', '--data', str(data), '--out', str(tmp_path / 'y'), '--resume',
                 '--seeds', '0,1']) == 2
    assert 'nothing to resume' in capsys.readouterr().err
    for bad in (['--seeds', 'a,b'], ['--seed', '1', '--seeds', '0,1']):
        with pytest.raises(SystemExit):
            main(['train', '--data', str(data), '--out', str(tmp_path / 'z'), *bad])


def test_documented_default_config_is_the_built_in_default(project_root: Path) -> None:
    """config/defaults/train.yaml lists every field with the value the code uses."""
    from uav_predict.training.config import load_run_config

    path = project_root / 'config' / 'defaults' / 'train.yaml'
    assert load_run_config(path) == RunConfig()
    document = yaml.safe_load(path.read_text(encoding='utf-8'))
    for section in dataclasses.fields(RunConfig):
        fields = dataclasses.fields(getattr(RunConfig(), section.name))
        assert {f.name for f in fields} == set(document[section.name]), section.name


def test_the_paper_config_loads_and_differs_from_the_defaults_in_the_recipe(
        project_root: Path) -> None:
    """config/paper/train.yaml (the paper's settings) loads, lists every field, and differs
    from the shipped recipe exactly in the fields the recipe sets otherwise."""
    from uav_predict.training.config import load_run_config

    path = project_root / 'config' / 'paper' / 'train.yaml'
    paper = load_run_config(path)
    document = yaml.safe_load(path.read_text(encoding='utf-8'))
    for section in dataclasses.fields(RunConfig):
        fields = dataclasses.fields(getattr(RunConfig(), section.name))
        assert {f.name for f in fields} == set(document[section.name]), section.name
    paper_values, default_values = to_mapping(paper), to_mapping(RunConfig())
    changed = {f'{section}.{key}' for section, values in paper_values.items()
               for key, value in values.items() if default_values[section][key] != value}
    assert changed == {'model.components', 'model.presence_input',
                       'augment.noise_correlation_frames', 'augment.jump_fraction',
                       'augment.jump_px', 'augment.jump_distribution',
                       'augment.artefacts_on_targets', 'augment.miss_fraction', 'train.stride',
                       'train.epochs', 'train.patience'}
    assert paper.model.components == 1 and paper.train.epochs == 100


def test_the_label_styles_expert_config_is_the_recipe_with_label_styles(
        project_root: Path) -> None:
    """config/defaults/train_label_styles.yaml (the default model's second expert) differs
    from the shipped recipe in the share of label-styled windows and in having no missed
    detections and no presence input, only."""
    from uav_predict.training.config import load_run_config

    styles = load_run_config(project_root / 'config' / 'defaults' / 'train_label_styles.yaml')
    assert styles.augment.label_style_fraction == 0.4
    assert styles.augment.miss_fraction == 0.0 and not styles.model.presence_input
    recipe = RunConfig()
    assert dataclasses.replace(
        styles, model=dataclasses.replace(styles.model, presence_input=True),
        augment=dataclasses.replace(styles.augment, label_style_fraction=0.0,
                                    miss_fraction=recipe.augment.miss_fraction)) == recipe
