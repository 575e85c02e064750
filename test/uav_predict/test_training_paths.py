"""config.yaml records the data path and command without machine-specific absolute paths."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pytest
import yaml

from uav_predict.commands.train import _command_line, configure_parser
from uav_predict.training.config import RunConfig
from uav_predict.training.record import config_document, portable_path


def parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    configure_parser(parser)
    return parser.parse_args(argv)


def testportable_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    project = tmp_path / 'project'
    (project / 'out').mkdir(parents=True)
    monkeypatch.chdir(project)
    assert portable_path('out/data') == 'out/data'  # relative: as given
    assert portable_path('../shared/data') == '../shared/data'
    assert portable_path(str(project / 'out' / 'data')) == 'out/data'  # inside the cwd
    assert portable_path(str(tmp_path / 'elsewhere' / 'd_ptz05')) == 'd_ptz05'  # outside
    assert portable_path('/') == '/'


def test_command_line_without_machine_paths(tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    project = tmp_path / 'project'
    project.mkdir()
    monkeypatch.chdir(project)
    outside = tmp_path / 'exp'
    argv = ['--data', str(outside / 'd_ptz05'), '--out', str(project / 'out' / 'm'),
            '--config', 'train.yaml', '--seed', '0']
    monkeypatch.setattr(sys, 'argv', [str(project / '.venv' / 'bin' / 'uav-predict'),
                                      'train', *argv])
    command = _command_line(parse(argv))
    assert command == ('uav-predict train --data d_ptz05 --out out/m --config train.yaml '
                       '--seed 0')
    # The process's own argv, in another order, is recorded too, portable.
    monkeypatch.setattr(sys, 'argv', [str(project / '.venv' / 'bin' / 'uav-predict'),
                                      'train', '--seed', '0', *argv[:-2],
                                      f'--x={outside}/y'])
    command = _command_line(parse(argv))
    assert command.endswith('  # in: .venv/bin/uav-predict train --seed 0 --data d_ptz05 '
                            '--out out/m --config train.yaml --x=y')
    assert str(tmp_path) not in command


def test_config_document_records_portable_paths(tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    text = config_document(
        RunConfig(), data_path=str(tmp_path / 'out' / 'data'),
        command_line='uav-predict train --data /somewhere/else/d_ptz05 --out out/m',
        windows={'train': 1, 'validation': 1}, baselines={}, resumed=[])
    document = yaml.safe_load(text)
    assert document['data'] == 'out/data'
    assert document['command'] == 'uav-predict train --data d_ptz05 --out out/m'
    assert str(tmp_path) not in text
    relative = yaml.safe_load(config_document(
        RunConfig(), data_path='out/default_data', command_line=None, windows={}, baselines={},
        resumed=[]))
    assert relative['data'] == 'out/default_data' and relative['command'] is None
