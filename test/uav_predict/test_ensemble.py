"""The ensemble model folder: an equal-weight mixture of independently trained members."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from member_helpers import perturbed_member

from uav_predict.checkpoint import save_checkpoint
from uav_predict.ensemble_network import FusedMdnLstm
from uav_predict.errors import CheckpointError
from uav_predict.model import MdnLstm, ModelConfig
from uav_predict.predictors.base import ImageFrames
from uav_predict.predictors.rnn_mdn import EnsemblePredictor, load_predictor


def _member(folder: Path, seed: int, **config: object) -> Path:
    torch.manual_seed(seed)
    folder.mkdir(parents=True)
    save_checkpoint(folder / 'model.pt', MdnLstm(ModelConfig(**config)))
    return folder


def _track(count: int = 5) -> np.ndarray:
    t = np.arange(8, dtype=float)[None, :, None]
    rng = np.random.default_rng(0)
    return rng.uniform(0, 600, (count, 1, 2)) + rng.normal(0, 3, (count, 1, 2)) * t


def test_ensemble_is_the_equal_weight_mixture_of_its_members(tmp_path: Path) -> None:
    _member(tmp_path / 'a', 0, components=1)
    _member(tmp_path / 'b', 1, components=2)
    (tmp_path / 'ensemble.yaml').write_text('members: [a, b]\n', encoding='utf-8')
    ensemble = load_predictor(tmp_path)
    assert isinstance(ensemble, EnsemblePredictor)
    assert ensemble.name == 'rnn_mdn' and ensemble.horizon == 12
    observed = _track()
    a = load_predictor(tmp_path / 'a').predict(observed)
    b = load_predictor(tmp_path / 'b').predict(observed)
    both = ensemble.predict(observed)
    assert both.components == 3
    np.testing.assert_allclose(both.weight.sum(axis=2), 1.0)
    np.testing.assert_allclose(both.point_px(), 0.5 * (a.point_px() + b.point_px()))
    # Disagreement between members widens the mixture beyond their average covariance.
    within = 0.5 * (a.moment_matched_cov_px2() + b.moment_matched_cov_px2())
    spread = np.linalg.eigvalsh(both.moment_matched_cov_px2() - within)
    assert spread.min() > -1e-9


@pytest.mark.parametrize(('text', 'match'), [
    ('members: []\n', 'non-empty list'),
    ('members: a\n', 'non-empty list'),
    (': : :\n', 'cannot read ensemble file'),
    ('members: [missing]\n', 'missing'),
])
def test_malformed_ensemble_file_names_the_problem(tmp_path: Path, text: str,
                                                   match: str) -> None:
    _member(tmp_path / 'a', 0)
    (tmp_path / 'ensemble.yaml').write_text(text, encoding='utf-8')
    with pytest.raises(CheckpointError, match=match):
        load_predictor(tmp_path)


def test_experts_have_equal_weight_shared_by_their_members(tmp_path: Path) -> None:
    for name, seed in (('a', 0), ('b', 1), ('c', 2)):
        _member(tmp_path / name, seed, components=2)
    (tmp_path / 'ensemble.yaml').write_text(
        'members: [a, b, c]\nexperts: {first: [a, b], second: [c]}\n', encoding='utf-8')
    ensemble = load_predictor(tmp_path)
    assert isinstance(ensemble, EnsemblePredictor)
    assert ensemble.expert_names == ('first', 'second')
    np.testing.assert_array_equal(ensemble.component_expert, [0, 0, 0, 0, 1, 1])
    observed = _track()
    parts = [load_predictor(tmp_path / n).predict(observed) for n in 'abc']
    made = ensemble.predict(observed)  # the stacked path
    np.testing.assert_allclose(made.weight[..., :4].sum(axis=2), 0.5, rtol=1e-5)
    np.testing.assert_allclose(made.weight[..., 4:].sum(axis=2), 0.5, rtol=1e-5)
    expected = 0.25 * (parts[0].point_px() + parts[1].point_px()) + 0.5 * parts[2].point_px()
    np.testing.assert_allclose(made.point_px(), expected, rtol=1e-4, atol=1e-3)
    one_by_one = EnsemblePredictor(ensemble.members, experts=[(0, 1), (2,)], lean=False,
                                   fuse_max_tracks=0).predict(observed)
    np.testing.assert_allclose(one_by_one.weight, made.weight, rtol=1e-5)


@pytest.mark.parametrize(('experts', 'match'), [
    ('experts: [a, b]', 'expected "experts: {name'),
    ('experts: {one: [a]}', 'every member must be in exactly one expert'),
    ('experts: {one: [a, b], two: [b]}', 'every member must be in exactly one expert'),
    ('experts: {one: [a], two: [z]}', "'z' is not a member"),
    ('experts: {one: []}', 'non-empty lists'),
])
def test_malformed_experts_name_the_problem(tmp_path: Path, experts: str, match: str) -> None:
    _member(tmp_path / 'a', 0)
    _member(tmp_path / 'b', 1)
    (tmp_path / 'ensemble.yaml').write_text(f'members: [a, b]\n{experts}\n',
                                            encoding='utf-8')
    with pytest.raises(CheckpointError, match=match):
        load_predictor(tmp_path)


def test_members_with_other_horizons_are_refused(tmp_path: Path) -> None:
    _member(tmp_path / 'a', 0)
    _member(tmp_path / 'b', 1, horizon=8)
    (tmp_path / 'ensemble.yaml').write_text('members: [a, b]\n', encoding='utf-8')
    with pytest.raises(CheckpointError, match='disagree'):
        load_predictor(tmp_path)


@pytest.mark.parametrize('config', [{'components': 3}, {'components': 2,
                                                        'position_input': True}])
def test_fused_ensemble_equals_its_members_one_by_one(config: dict[str, object]) -> None:
    members = [perturbed_member(seed, **config) for seed in range(3)]
    # The previous dispatch (lean=False; the stacked default: test_lean_inference.py).
    fused = EnsemblePredictor(members, fuse_max_tracks=30, lean=False)
    one_by_one = EnsemblePredictor(members, fuse_max_tracks=0, lean=False)
    assert fused.fused is not None and one_by_one.fused is None
    observed = _track(30)
    frames = ImageFrames(np.tile([[320.0, 256.0]], (30, 1)), np.full(30, 640.0))
    a, b = fused.predict(observed, frames), one_by_one.predict(observed, frames)
    assert a.components == b.components == 3 * int(config['components'])
    np.testing.assert_allclose(a.mean_px, b.mean_px, rtol=1e-6, atol=1e-4)
    np.testing.assert_allclose(a.cov_px2, b.cov_px2, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(a.weight, b.weight, atol=1e-6)
    # The members really differ: a mapping error between them could not hide.
    first, second = (m.predict(observed, frames) for m in members[:2])
    assert np.abs(first.point_px() - second.point_px()).max() > 1.0
    assert np.abs(first.weight - second.weight).max() > 0.05
    # The two paths round the weights differently (log-softmax vs softmax x 1/M), so the
    # bits tell which one ran: above fuse_max_tracks the members run one by one.
    assert not np.array_equal(a.weight, b.weight)
    bigger = np.concatenate([observed, _track(1)])
    frames = ImageFrames(np.tile([[320.0, 256.0]], (31, 1)), np.full(31, 640.0))
    np.testing.assert_array_equal(fused.predict(bigger, frames).weight,
                                  one_by_one.predict(bigger, frames).weight)


def test_members_of_different_configs_are_not_fused() -> None:
    members = [perturbed_member(0), perturbed_member(1, components=2)]
    assert EnsemblePredictor(members).fused is None
    assert EnsemblePredictor(members).stacked is None
    assert EnsemblePredictor(members, lean=False).fused is None
    with pytest.raises(ValueError, match='same config'):
        FusedMdnLstm([m.model for m in members])


def _experts_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, '-m', 'uav_predict.cli', 'experts', *args],
                          capture_output=True, text=True, timeout=300, check=False)


@pytest.mark.slow
def test_experts_command_writes_an_ensemble_that_loads(tmp_path: Path) -> None:
    for name, seed in (('seed0', 0), ('seed1', 1), ('styles/seed0', 2)):
        _member(tmp_path / name, seed)
    (tmp_path / 'ensemble.yaml').write_text('members: [seed0, seed1]\n', encoding='utf-8')
    before = (tmp_path / 'ensemble.yaml').read_bytes()
    args = (str(tmp_path), 'anti_uav=seed0,seed1', 'label_styles=styles/seed0')
    refused = _experts_cli(*args)
    assert refused.returncode == 2 and 'pass --overwrite' in refused.stderr
    assert (tmp_path / 'ensemble.yaml').read_bytes() == before
    missing = _experts_cli(*args[:2], 'label_styles=nowhere', '--overwrite')
    assert missing.returncode == 2 and 'nowhere' in missing.stderr
    assert len(missing.stderr.strip().splitlines()) == 1, missing.stderr
    assert (tmp_path / 'ensemble.yaml').read_bytes() == before
    done = _experts_cli(*args, '--overwrite')
    assert done.returncode == 0, done.stderr
    ensemble = load_predictor(tmp_path)
    assert isinstance(ensemble, EnsemblePredictor)
    assert ensemble.expert_names == ('anti_uav', 'label_styles')
    np.testing.assert_array_equal(ensemble.component_expert, [0, 0, 0, 0, 0, 0, 1, 1, 1])


@pytest.mark.parametrize('word', ['anti_uav', '=seed0', 'a=seed0,', 'a=seed0 a=seed1'])
def test_experts_command_refuses_malformed_groups(tmp_path: Path, word: str) -> None:
    _member(tmp_path / 'seed0', 0)
    _member(tmp_path / 'seed1', 1)
    result = _experts_cli(str(tmp_path), *word.split())
    assert result.returncode == 2 and 'NAME=MEMBER' in result.stderr, result.stderr
    assert not (tmp_path / 'ensemble.yaml').exists()
