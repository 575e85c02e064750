"""Odd but real inputs of ``uav-predict``: pickled objects as a model, file names that are not
UTF-8. Each goes through the real command (``python -m uav_predict.cli``) on real files."""

from __future__ import annotations

import csv
import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

CLI = [sys.executable, '-m', 'uav_predict.cli']
TIMEOUT_S = 300


class Payload:
    """An arbitrary class: what a pickle of something other than a state_dict holds."""

    def __init__(self) -> None:
        self.weights = [1.0, 2.0]


def _run(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *argv], capture_output=True, text=True, timeout=TIMEOUT_S,
                          errors='backslashreplace', check=False)


def _track_lines(frames: int, seed: int) -> str:
    """A smooth 10 x 6 px box track in the Anti-UAV txt layout."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames, dtype=float)
    uv = np.stack([200 + 3 * t + 20 * np.sin(t / 15), 250 + 10 * np.cos(t / 9)], axis=1)
    uv += rng.normal(scale=0.7, size=uv.shape)
    return '\n'.join(f'{u - 5:.2f},{v - 3:.2f},10,6' for u, v in uv) + '\n'


def _json_track(frames: int, seed: int) -> str:
    """The same kind of track in the Anti-UAV json layout."""
    rows = [[float(v) for v in line.split(',')]
            for line in _track_lines(frames, seed).splitlines()]
    return json.dumps({'exist': [1] * len(rows), 'gt_rect': rows})


# --- a pickle of something else as model.pt -----------------------------------------------------

def _torch_saved_object(path: Path) -> None:
    torch.save(Payload(), path)


def _plain_pickle(path: Path) -> None:
    path.write_bytes(pickle.dumps(Payload(), protocol=4))


def _torch_saved_list(path: Path) -> None:
    torch.save([1, 2, {'a': (3,)}], path)


@pytest.mark.parametrize('write', [_torch_saved_object, _plain_pickle, _torch_saved_list],
                         ids=['torch_save_object', 'plain_pickle', 'torch_save_list'])
def test_a_pickle_as_model_is_one_error_line(tmp_path: Path, write) -> None:
    model = tmp_path / 'model'
    model.mkdir()
    write(model / 'model.pt')
    annotations = tmp_path / 'seq.txt'
    annotations.write_text(_track_lines(60, 0), encoding='utf-8')
    result = _run('evaluate', '--annotations', str(annotations), '--out', str(tmp_path / 'ev'),
                  '--model', str(model), '--models', 'rnn_mdn', '--no-progress')
    assert result.returncode == 2, result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith('uav-predict evaluate: error: checkpoint '), lines
    assert str(model / 'model.pt') in lines[0]
    assert '\x1b' not in lines[0]  # no terminal escapes from torch's message


def test_the_predictor_node_loads_a_pickle_as_model_without_a_warning(tmp_path: Path) -> None:
    # the node's model loading (no ROS needed): it falls back and says why, in its own line
    _plain_pickle(tmp_path / 'model.pt')
    script = ('import sys\n'
              'from uav_predict.ros.predictor_config import PredictorNodeConfig, load_models\n'
              'print(load_models(PredictorNodeConfig(model_dir=sys.argv[1]))[2])\n')
    result = subprocess.run([sys.executable, '-W', 'default', '-c', script, str(tmp_path)],
                            capture_output=True, text=True, timeout=TIMEOUT_S, check=True)
    assert result.stderr == ''
    assert 'kalman_cv only (cannot load model' in result.stdout
    assert 'not a safe torch file' in result.stdout


# --- file names that are not UTF-8 --------------------------------------------------------------

def _examples_written(out: Path) -> list[str]:
    """The example figures of an evaluation in ``out``, after checking its tables."""
    with (out / 'metrics.csv').open(encoding='utf-8', newline='') as handle:
        assert list(csv.DictReader(handle))
    assert (out / 'calibration.png').is_file()
    return sorted(p.name for p in (out / 'examples').iterdir())


@pytest.mark.parametrize('layout', ['txt_file', 'json_folder', 'annotations_folder'])
def test_annotation_names_that_are_not_utf8_are_evaluated(tmp_path: Path, layout: str) -> None:
    root = os.fsencode(tmp_path)
    if layout == 'txt_file':  # <dir>/seq_\xff.txt
        folder = root + b'/ann'
        os.mkdir(folder)
        with open(folder + b'/seq_\xff.txt', 'w', encoding='utf-8') as handle:
            handle.write(_track_lines(80, 1))
    elif layout == 'json_folder':  # <dir>/seq_\xff\xfe/IR_label.json
        folder = root + b'/ann'
        os.makedirs(folder + b'/seq_\xff\xfe')
        with open(folder + b'/seq_\xff\xfe/IR_label.json', 'w', encoding='utf-8') as handle:
            handle.write(_json_track(80, 2))
    else:  # the folder given itself: ann_\xff/seq.txt
        folder = root + b'/ann_\xff'
        os.mkdir(folder)
        with open(folder + b'/seq.txt', 'w', encoding='utf-8') as handle:
            handle.write(_track_lines(80, 3))
    out = tmp_path / 'ev'
    result = subprocess.run([*CLI, 'evaluate', '--annotations', folder, '--out', str(out),
                             '--models', 'kalman_cv,last_point', '--no-progress',
                             '--examples', '2'],
                            capture_output=True, timeout=TIMEOUT_S, check=False)
    stderr = result.stderr.decode(errors='backslashreplace')
    assert result.returncode == 0, stderr
    assert 'Traceback' not in stderr
    assert _examples_written(out) == ['example_00.png', 'example_01.png']
    markdown = (out / 'metrics.md').read_text(encoding='utf-8')
    if layout == 'annotations_folder':
        assert 'ann_\\xff (1 sequences)' in markdown
    else:
        assert 'ann (1 sequences)' in markdown


def test_a_name_that_is_not_utf8_is_named_with_escapes(tmp_path: Path) -> None:
    from uav_predict.data.annotations import read_annotations

    folder = os.fsencode(tmp_path)
    with open(folder + b'/seq_\xff.txt', 'w', encoding='utf-8') as handle:
        handle.write(_track_lines(30, 4))
    (tmp_path / 'seq_ü.txt').write_text(_track_lines(30, 5), encoding='utf-8')
    names = sorted(s.name for s in read_annotations(tmp_path))
    assert names == ['seq_\\xff', 'seq_ü']
    for name in names:
        name.encode('utf-8')  # valid Unicode: CSV, figures and ROS strings take it
