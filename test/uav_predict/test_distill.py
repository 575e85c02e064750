"""Tests of distillation: the teachers' draws follow their mixtures, a student learns its
teachers' forecast rather than the data's, runs resume exactly, mismatched teachers are
refused with a line naming the field."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from test_training import TINY, assert_resume_equals_uninterrupted_run, cv_tracks, with_train

from uav_common.configuration import to_mapping
from uav_common.errors import ConfigError
from uav_predict.checkpoint import load_model, save_checkpoint
from uav_predict.data.windows import cut_training_windows
from uav_predict.errors import CheckpointError, UavPredictError
from uav_predict.model import MdnLstm, ModelConfig, mixture_distribution
from uav_predict.training.config import RunConfig
from uav_predict.training.distill import DistillConfig, load_teachers, teacher_draws
from uav_predict.training.loop import augmented_inputs, train
from uav_predict.training.resume import check_resume_config


def offset_teacher(config: ModelConfig, offset: float, path: Path) -> Path:
    """A network that forecasts the constant-velocity baseline moved by ``offset`` window
    scales in x at every step, saved as a member folder."""
    torch.manual_seed(0)
    model = MdnLstm(config)
    last = model.head[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.view(config.horizon, config.components, 6)[:, :, 0] = offset
    path.mkdir()
    save_checkpoint(path / 'model.pt', model, epoch=1, val_nll=0.0)
    return path


def distilled(config: RunConfig, teachers: list[Path], weight: float) -> RunConfig:
    return dataclasses.replace(config, distill=DistillConfig(
        teachers=tuple(str(t) for t in teachers), samples=2, weight=weight))


def test_teacher_draws_follow_the_teachers_mixture() -> None:
    torch.manual_seed(3)
    config = ModelConfig(components=3, presence_input=False)
    teachers = [MdnLstm(config), MdnLstm(config)]
    for teacher in teachers:
        with torch.no_grad():
            teacher.head[-1].weight.normal_(0.0, 0.3)
    features = torch.randn(5, config.observed, config.input_features)
    draws = teacher_draws(teachers, features, 20_000, np.random.default_rng(0))
    assert draws.shape == (40_000, 5, config.horizon, 2)
    for index, teacher in enumerate(teachers):
        mixture = mixture_distribution(*teacher.mixture_parameters(features))
        own = draws[index * 20_000:(index + 1) * 20_000].double()
        spread = mixture.variance.sqrt()
        assert torch.all((own.mean(dim=0) - mixture.mean).abs() < 0.05 * spread)
        assert torch.allclose(own.var(dim=0).sqrt(), spread.double(), rtol=0.05)


def test_a_student_learns_its_teachers_forecast_not_the_data(tmp_path: Path) -> None:
    """A teacher that forecasts 3 window scales right of the baseline: the student with
    weight 1 learns that offset from the teacher alone; with weight 0 it learns the data."""
    tracks = cv_tracks(np.random.default_rng(4), 40)
    config = with_train(TINY, epochs=4)
    teacher = offset_teacher(config.model, 3.0, tmp_path / 'teacher')
    pupil = train(tracks, distilled(config, [teacher], 1.0), tmp_path / 'pupil',
                  progress=False)
    plain = train(tracks, distilled(config, [teacher], 0.0), tmp_path / 'plain',
                  progress=False)
    assert pupil.best_epoch >= 1 and plain.best_epoch >= 1
    windows = cut_training_windows(cv_tracks(np.random.default_rng(5), 20), 8, 12, 4)
    data = augmented_inputs(windows, None, np.random.default_rng(6), config.augment,
                            config.model)
    offsets = {}
    for name in ('pupil', 'plain'):
        student = load_model(tmp_path / name / 'last.pt')  # model.pt: best on the truth
        with torch.no_grad():
            mean = mixture_distribution(*student.mixture_parameters(data.features)).mean
        baseline = student.extrapolation @ data.features[..., 0:2]
        offsets[name] = float((mean - baseline)[..., 0].mean())
    assert offsets['pupil'] == pytest.approx(3.0, abs=0.5)
    assert abs(offsets['plain']) < 0.5


def test_a_distilled_run_resumes_exactly(tmp_path: Path) -> None:
    teacher = offset_teacher(TINY.model, 1.0, tmp_path / 'teacher')
    assert_resume_equals_uninterrupted_run(cv_tracks(np.random.default_rng(7), 20),
                                           distilled(TINY, [teacher], 0.5), tmp_path,
                                           epochs=3, stop=1)


def test_a_teacher_must_read_the_students_inputs(tmp_path: Path) -> None:
    teacher = offset_teacher(TINY.model, 0.0, tmp_path / 'teacher')
    presence = TINY.model.presence_input
    student = dataclasses.replace(TINY.model, horizon=10, presence_input=not presence)
    with pytest.raises(UavPredictError, match=r'teacher .*teacher differs from the student in '
                       rf'model\.horizon \(12 != 10\), model\.presence_input \({presence} '
                       rf'!= {not presence}\)'):
        load_teachers(DistillConfig(teachers=(str(teacher),)), student)
    assert len(load_teachers(DistillConfig(teachers=(str(teacher / 'model.pt'),)),
                             TINY.model)) == 1
    with pytest.raises(CheckpointError, match='missing does not exist or is not a file'):
        load_teachers(DistillConfig(teachers=(str(tmp_path / 'missing'),)), TINY.model)
    unfinished = tmp_path / 'unfinished'
    unfinished.mkdir()
    (teacher / 'model.pt').rename(unfinished / 'model.partial.pt')
    with pytest.raises(CheckpointError, match='unfinished training run'):
        load_teachers(DistillConfig(teachers=(str(unfinished),)), TINY.model)
    with pytest.raises(CheckpointError, match='missing does not exist or is not a file'):
        train(cv_tracks(np.random.default_rng(8), 10),
              distilled(TINY, [tmp_path / 'missing'], 1.0), tmp_path / 'run', progress=False)
    assert not (tmp_path / 'run' / 'last.pt').exists()


def test_a_run_stored_without_a_distill_section_resumes_as_one_without_teachers() -> None:
    stored = {k: v for k, v in to_mapping(TINY).items() if k != 'distill'}
    check_resume_config(stored, TINY, Path('last.pt'))
    with pytest.raises(ConfigError, match=r'differs from the interrupted run in '
                       r'distill\.teachers \(only'):
        check_resume_config({**stored, 'distill': {**to_mapping(DistillConfig()),
                                                   'teachers': ['elsewhere']}},
                            TINY, Path('last.pt'))
