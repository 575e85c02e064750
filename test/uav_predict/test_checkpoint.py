"""Tests of checkpoint files: round trip, and clear errors for every kind of bad file."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

from uav_common.configuration import to_mapping
from uav_predict.checkpoint import FORMAT, load_model, read_checkpoint, save_checkpoint
from uav_predict.errors import CheckpointError
from uav_predict.model import MdnLstm, ModelConfig
from uav_predict.predictors.rnn_mdn import load_predictor


@pytest.fixture
def saved(tmp_path: Path) -> tuple[Path, MdnLstm]:
    torch.manual_seed(0)
    model = MdnLstm(ModelConfig(components=2, hidden_size=16)).eval()
    path = save_checkpoint(tmp_path / 'model.pt', model, epoch=3)
    return path, model


def test_round_trip_gives_the_same_predictions(saved: tuple[Path, MdnLstm]) -> None:
    path, model = saved
    observed = np.cumsum(np.random.default_rng(0).normal(0, 4, (4, 8, 2)), axis=1) + 300
    loaded = load_predictor(path.parent)
    assert loaded.config == model.config
    assert read_checkpoint(path)['epoch'] == 3
    expected = load_predictor(path).predict(observed)
    with torch.no_grad():
        loc, _, _ = model.predict_px(torch.as_tensor(observed, dtype=torch.float32))
    np.testing.assert_allclose(expected.mean_px, loc.numpy(), atol=1e-3)
    np.testing.assert_array_equal(loaded.predict(observed).mean_px, expected.mean_px)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match=r'nowhere\.pt does not exist'):
        load_model(tmp_path / 'nowhere.pt')
    with pytest.raises(CheckpointError, match=r'model\.pt does not exist'):
        load_predictor(tmp_path)


def test_truncated_file(saved: tuple[Path, MdnLstm]) -> None:
    path, _ = saved
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=rf'{path}.*truncated, corrupt'):
        load_model(path)


@pytest.mark.parametrize('raw', [b'\x80\x02J\x01', b'\x80\x02G\x01\x02'])
def test_a_pickle_cut_inside_a_number_is_corrupt(tmp_path: Path, raw: bytes) -> None:
    # a legacy (non-zip) pickle whose integer or float operand is cut short: the unpickler
    # raises struct.error (found by test_checkpoint_fuzz)
    path = tmp_path / 'cut.pt'
    path.write_bytes(raw)
    with pytest.raises(CheckpointError, match=rf'{path}.*truncated, corrupt'):
        load_model(path)


def test_corrupt_file(tmp_path: Path) -> None:
    path = tmp_path / 'noise.pt'
    path.write_bytes(np.random.default_rng(0).bytes(5000))
    with pytest.raises(CheckpointError, match=rf'{path}.*truncated, corrupt'):
        load_model(path)


@pytest.mark.filterwarnings('ignore:Detected pickle protocol')
def test_pickled_objects_are_refused(tmp_path: Path) -> None:
    path = tmp_path / 'pickled.pt'
    torch.save({'format': FORMAT, 'version': 1, 'payload': Path('/etc/passwd')}, path)
    with pytest.raises(CheckpointError, match='not a safe torch file'):
        load_model(path)
    plain = tmp_path / 'plain.pkl'
    plain.write_bytes(pickle.dumps({'format': FORMAT}))
    with pytest.raises(CheckpointError, match=r'plain\.pkl'):
        load_model(plain)


def test_foreign_state_dict(tmp_path: Path) -> None:
    path = tmp_path / 'linear.pt'
    torch.save(torch.nn.Linear(3, 2).state_dict(), path)
    with pytest.raises(CheckpointError,
                       match=r'not a uav_predict RNN-MDN.*bare state_dict.*weight'):
        load_model(path)


def test_weights_that_do_not_match_the_config(saved: tuple[Path, MdnLstm],
                                              tmp_path: Path) -> None:
    path, model = saved
    data = torch.load(path, weights_only=True)
    data['model_config'] = to_mapping(ModelConfig(components=2, hidden_size=32))
    mismatched = tmp_path / 'mismatched.pt'
    torch.save(data, mismatched)
    with pytest.raises(CheckpointError,
                       match=r'mismatched\.pt.*do not match.*wrong shape.*lstm\.weight_hh_l0'):
        load_model(mismatched)

    other = torch.nn.Linear(3, 2).state_dict()
    data['model_config'] = to_mapping(model.config)
    data['state_dict'] = other
    foreign = tmp_path / 'foreign_weights.pt'
    torch.save(data, foreign)
    with pytest.raises(CheckpointError, match=r'missing .*unexpected bias, weight'):
        load_model(foreign)


def test_invalid_config_and_version(saved: tuple[Path, MdnLstm], tmp_path: Path) -> None:
    path, _ = saved
    data = torch.load(path, weights_only=True)
    data['model_config'] = {**data['model_config'], 'components': 0}
    bad = tmp_path / 'bad_config.pt'
    torch.save(data, bad)
    with pytest.raises(CheckpointError, match=r'invalid model config.*components'):
        load_model(bad)
    data = torch.load(path, weights_only=True)
    data['version'] = 99
    newer = tmp_path / 'newer.pt'
    torch.save(data, newer)
    with pytest.raises(CheckpointError, match='version 99'):
        load_model(newer)


def test_non_finite_weights(saved: tuple[Path, MdnLstm], tmp_path: Path) -> None:
    path, _ = saved
    data = torch.load(path, weights_only=True)
    data['state_dict']['head.2.bias'][0] = float('nan')
    bad = tmp_path / 'nan.pt'
    torch.save(data, bad)
    with pytest.raises(CheckpointError, match='non-finite'):
        load_model(bad)
