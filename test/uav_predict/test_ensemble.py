"""The ensemble model folder: an equal-weight mixture of independently trained members."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from uav_predict.checkpoint import save_checkpoint
from uav_predict.errors import CheckpointError
from uav_predict.model import MdnLstm, ModelConfig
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
    _member(tmp_path / 'a', 0)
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


def test_members_with_other_horizons_are_refused(tmp_path: Path) -> None:
    _member(tmp_path / 'a', 0)
    _member(tmp_path / 'b', 1, horizon=8)
    (tmp_path / 'ensemble.yaml').write_text('members: [a, b]\n', encoding='utf-8')
    with pytest.raises(CheckpointError, match='disagree'):
        load_predictor(tmp_path)
