"""Untrusted files given to ``uav-predict`` give one line and exit code 2, never a traceback:
training configs, model folders (checkpoint configs, ensembles),
dataset manifests and bag metadata, each a real file through the real CLI or loader."""

from __future__ import annotations

import io
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from uav_common.bag_reader import read_observation_bag
from uav_common.errors import BagError
from uav_predict.checkpoint import save_checkpoint
from uav_predict.model import MdnLstm, ModelConfig

DEEP = 100_000
SAMPLE_BAG = Path(__file__).resolve().parents[2] / 'bags' / 'anti_uav410_val_sample'


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, '-m', 'uav_predict.cli', *args],
                          capture_output=True, text=True, timeout=300, check=False)


def _one_line_error(result: subprocess.CompletedProcess[str], prefix: str) -> str:
    assert result.returncode == 2, result.stderr
    assert 'Traceback' not in result.stderr, result.stderr
    lines = [line for line in result.stderr.strip().splitlines()
             if 'warning' not in line.lower()]
    assert len(lines) == 1 and lines[0].startswith(prefix), result.stderr
    return lines[0]


@pytest.fixture(scope='module')
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp('synth') / 'ds'
    subprocess.run([sys.executable, '-m', 'uav_synth.cli', 'generate', '--count', '6', '--seed',
                    '0', '--workers', '1', '--no-progress', '--out', str(out)], check=True,
                   capture_output=True, timeout=300)
    return out


@pytest.mark.parametrize(('content', 'expected'), [
    (b'\xd1\x80\xff\xfe' * 64, r'is not UTF-8 text \(byte 0xff at offset 2\)'),
    (b'[' * DEEP, 'is nested too deeply to parse'),
    (b'model: [1]\n', r"config section 'model' must be a mapping, got list: \[1\]"),
    (b'train: 5\n', "config section 'train' must be a mapping, got int: 5"),
    (b'model:\n  hidden_size: 1000000\n',
     r'model\.hidden_size=1000000 is invalid: must be an integer from 1 to 4096'),
    (b'model:\n  observed: true\n', r'model\.observed=True is invalid'),
    (b'augment:\n  jump_px: [true, 5]\n', r'augment\.jump_px\[0\]=True is invalid'),
], ids=['binary', 'deep', 'model_list', 'train_int', 'hidden_size', 'observed_bool',
        'jump_bool'])
def test_train_with_a_bad_config_file(tmp_path: Path, dataset: Path, content: bytes,
                                      expected: str) -> None:
    config = tmp_path / 'bad.yaml'
    config.write_bytes(content)
    line = _one_line_error(_cli('train', '--data', str(dataset), '--out', str(tmp_path / 'm'),
                                '--config', str(config)), 'uav-predict train: error: ')
    assert re.search(expected, line), line
    assert not (tmp_path / 'm').exists()


def _huge_config_checkpoint(folder: Path, **changes: object) -> Path:
    """A real checkpoint whose stored model config was edited afterwards."""
    folder.mkdir(parents=True)
    path = save_checkpoint(folder / 'model.pt', MdnLstm(ModelConfig(hidden_size=4)))
    data = torch.load(path, weights_only=True)
    data['model_config'].update(changes)
    buffer = io.BytesIO()
    torch.save(data, buffer)
    path.write_bytes(buffer.getvalue())
    return folder


@pytest.mark.parametrize(('changes', 'expected'), [
    ({'hidden_size': 1_000_000}, r'model_config\.hidden_size=1000000 is invalid'),
    ({'hidden_size': 1e6}, r'model_config\.hidden_size=1000000\.0 is invalid'),
    ({'hidden_size': 4000, 'embedding_size': 4000}, r'model size=\d+ is invalid: must be at '
                                                    r'most 50000000 weights'),
    ({'components': True}, r'model_config\.components=True is invalid'),
], ids=['int', 'float', 'total', 'bool'])
def test_evaluate_with_an_absurd_checkpoint_config(tmp_path: Path, dataset: Path,
                                                   changes: dict, expected: str) -> None:
    """The config is refused before the network is built (1e6 hidden units: 16 TB)."""
    model = _huge_config_checkpoint(tmp_path / 'model', **changes)
    line = _one_line_error(_cli('evaluate', '--annotations', str(dataset), '--model',
                                str(model), '--models', 'rnn_mdn', '--out',
                                str(tmp_path / 'ev'), '--no-progress'),
                           'uav-predict evaluate: error: ')
    assert 'has an invalid model config' in line and re.search(expected, line), line


@pytest.mark.parametrize(('ensemble', 'expected'), [
    ("members: ['.']\n", r"member '\.' is the ensemble's own folder"),
    ('members: [inner]\n', r"member 'inner' is itself an ensemble"),
    ('members: [a, ./a]\n', r"member '\./a' is listed twice"),
    ('[' * DEEP, 'is nested too deeply to parse'),
], ids=['self', 'nested', 'twice', 'deep'])
def test_evaluate_with_a_bad_ensemble(tmp_path: Path, dataset: Path, ensemble: str,
                                      expected: str) -> None:
    model = tmp_path / 'model'
    _huge_config_checkpoint(model / 'a')
    (model / 'inner').mkdir()
    (model / 'inner' / 'ensemble.yaml').write_text("members: ['..']\n", encoding='utf-8')
    (model / 'ensemble.yaml').write_text(ensemble, encoding='utf-8')
    line = _one_line_error(_cli('evaluate', '--annotations', str(dataset), '--model',
                                str(model), '--models', 'rnn_mdn', '--out',
                                str(tmp_path / 'ev'), '--no-progress'),
                           'uav-predict evaluate: error: ')
    assert re.search(expected, line), line


@pytest.mark.parametrize('manifest', [b'[' * DEEP + b']' * DEEP, b'{"a":' * DEEP,
                                      b'\xff\xfe\x00garbage'], ids=['array', 'object', 'binary'])
def test_train_and_evaluate_on_a_garbage_manifest(tmp_path: Path, dataset: Path,
                                                  manifest: bytes) -> None:
    data = tmp_path / 'ds'
    shutil.copytree(dataset, data)
    (data / 'manifest.json').write_bytes(manifest)
    for command, args in (('train', ('--data', str(data), '--out', str(tmp_path / 'm'))),
                          ('evaluate', ('--annotations', str(data), '--models', 'kalman_cv',
                                        '--out', str(tmp_path / 'ev'), '--no-progress'))):
        line = _one_line_error(_cli(command, *args), f'uav-predict {command}: error: ')
        assert 'manifest' in line, line


@pytest.mark.parametrize('metadata', [bytes(range(128, 256)) * 8, b'[' * DEEP],
                         ids=['binary', 'deep'])
def test_a_garbage_bag_metadata_is_a_bag_error(tmp_path: Path, metadata: bytes) -> None:
    bag = tmp_path / 'bag'
    shutil.copytree(SAMPLE_BAG, bag)
    (bag / 'metadata.yaml').write_bytes(metadata)
    with pytest.raises(BagError, match=rf'cannot read bag {bag}: its metadata.yaml') as info:
        read_observation_bag(bag)
    assert '\n' not in str(info.value)


def test_a_100k_deep_sequence_table_is_a_bag_error(tmp_path: Path) -> None:
    """A bag without CRCs (written by plain rosbags) whose metadata.yaml sequence table is a
    100k-deep JSON string: a BagError when the table is read, not a RecursionError."""
    import numpy as np
    import yaml
    from rosbags.rosbag2 import StoragePlugin, Writer

    from uav_common.bags import OBSERVATION_TOPIC, OBSERVATION_TYPE, TYPESTORE, observation_cdr
    from uav_predict.bag_replay import SEQUENCES_KEY, replayed_sequences

    bag = tmp_path / 'bag'
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection(OBSERVATION_TOPIC, OBSERVATION_TYPE, typestore=TYPESTORE)
        for i in range(4):
            writer.write(conn, i, observation_cdr(i, np.array([1.0, 2.0]), 'cam'))
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text(encoding='utf-8'))
    meta['rosbag2_bagfile_information']['custom_data'] = {SEQUENCES_KEY: '[' * DEEP}
    (bag / 'metadata.yaml').write_text(yaml.safe_dump(meta), encoding='utf-8')
    with pytest.raises(BagError, match='is not a sequence table: maximum recursion depth'):
        replayed_sequences(read_observation_bag(bag))
