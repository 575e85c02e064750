"""Bad config files and dataset manifests give one line naming the full dotted path of the
field: the real CLI on real files, and the real loader for the
per-field checks."""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys
import typing
from pathlib import Path

import pytest

from uav_common.configuration import from_mapping, load_yaml, qualified_name
from uav_common.errors import ConfigError
from uav_common.sensors import Intrinsics
from uav_synth.pipeline import SynthConfig

DEEP = 100_000


def _generate(tmp_path: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, '-m', 'uav_synth.cli', 'generate', '--count', '3', '--seed', '0',
         '--workers', '1', '--no-progress', '--out', str(tmp_path / 'out'), *extra],
        capture_output=True, text=True, timeout=120, check=False)


def _one_line_error(result: subprocess.CompletedProcess[str], prefix: str) -> str:
    assert result.returncode == 2, result.stderr
    assert 'Traceback' not in result.stderr, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(prefix), result.stderr
    return lines[0]


@pytest.mark.parametrize(('content', 'expected'), [
    (b'\xd1\x80\xff\xfe' + bytes(range(256)) * 4, r'is not UTF-8 text \(byte 0xff at offset 2\)'),
    (b'[' * DEEP, 'is nested too deeply to parse'),
    (b'camera: [1, 2]\n', r"config section 'camera' must be a mapping, got list: \[1, 2\]"),
    (b'trajectory: 5\n', "config section 'trajectory' must be a mapping, got int: 5"),
    (b'camera:\n  intrinsics: {width_px: 640}\n',
     r"config section 'camera.intrinsics' is incomplete: missing camera.intrinsics.height_px, "
     r'camera.intrinsics.fx_px, camera.intrinsics.fy_px, camera.intrinsics.cx_px, '
     r'camera.intrinsics.cy_px'),
    (b'camera:\n  intrinsics: {width_px: 640, height_px: 512, fx_px: 800.0, fy_px: 800.0, '
     b'cx_px: 5000, cy_px: 256}\n',
     r'camera\.intrinsics\.cx_px=5000 is invalid: must be inside the image, between 0 and 640'),
    (b'trajectory:\n  fps: [true, true]\n',
     r'trajectory\.fps\[0\]=True is invalid: must be a number \(not true/false\)'),
    (b'camera:\n  near_m: "10"\n', r"camera\.near_m='10' is invalid: must be a number"),
    (b'camera:\n  intrinsics: {width_px: 640, height_px: 512, fx_px: -8, fy_px: 800.0, '
     b'cx_px: 50, cy_px: 256}\n',
     r'camera\.intrinsics\.fx_px=-8 is invalid: must be a positive finite number'),
    (b'camera:\n  intrinsics: {width_px: true, height_px: 512, fx_px: 8, fy_px: 800.0, '
     b'cx_px: 50, cy_px: 256}\n', r'camera\.intrinsics\.width_px=True is invalid'),
    (b'camera:\n  motion: {period_s: [5, 1]}\n', r'camera\.motion\.period_s=\(5, 1\) is invalid'),
    (b'trajectory:\n  waypoints: [3, 1000000000]\n', r'trajectory\.waypoints=.*at most 1000'),
    (b'checks:\n  max_step_px: 0\n', r'checks\.max_step_px=0 is invalid'),
    (b'camera:\n  1: 2\n  "a\\nb": 3\n', r"unknown config key\(s\): 1, 'a\\nb'"),
], ids=['binary', 'deep', 'camera_list', 'trajectory_int', 'partial_intrinsics',
        'cx_outside', 'fps_booleans', 'near_m_string', 'fx_negative', 'width_bool', 'period',
        'waypoints_cap', 'max_step', 'odd_keys'])
def test_generate_with_a_bad_config_file_prints_one_line(tmp_path: Path, content: bytes,
                                                         expected: str) -> None:
    config = tmp_path / 'bad.yaml'
    config.write_bytes(content)
    line = _one_line_error(_generate(tmp_path, '--config', str(config)),
                           'uav-synth generate: error: ')
    assert re.search(expected, line), line
    assert not (tmp_path / 'out').exists()


@pytest.mark.parametrize('content', [b'[' * DEEP + b']' * DEEP, b'\xff\xfe' * 100],
                         ids=['deep', 'binary'])
def test_overwrite_of_a_folder_with_a_garbage_manifest_is_refused_in_one_line(
        tmp_path: Path, content: bytes) -> None:
    (tmp_path / 'out').mkdir()
    (tmp_path / 'out' / 'manifest.json').write_bytes(content)
    line = _one_line_error(_generate(tmp_path, '--overwrite'), 'uav-synth generate: error: ')
    assert 'refusing to overwrite' in line


def test_a_complete_intrinsics_block_is_used(tmp_path: Path) -> None:
    config = tmp_path / 'ok.yaml'
    config.write_text('camera:\n  intrinsics: {width_px: 640, height_px: 512, fx_px: 800.0, '
                      'fy_px: 800.0, cx_px: 320, cy_px: 256}\n', encoding='utf-8')
    loaded = load_yaml(SynthConfig, config)
    assert loaded.camera.resolved_intrinsics == Intrinsics(640, 512, 800.0, 800.0, 320.0, 256.0)


def _leaves(cls: type, prefix: str = '') -> list[tuple[str, typing.Any]]:
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        inner = [a for a in typing.get_args(hint) if dataclasses.is_dataclass(a)]
        if dataclasses.is_dataclass(hint) or inner:
            out += _leaves(hint if dataclasses.is_dataclass(hint) else inner[0],
                           f'{prefix}{f.name}.')
        else:
            out.append((f'{prefix}{f.name}', hint))
    return out


def _nest(path: str, value: object) -> dict:
    doc: dict = {}
    node = doc
    parts = path.split('.')
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value
    return doc


def _complete(doc: dict) -> dict:
    """Fill the required keys of an explicit intrinsics block, so the leaf is what fails."""
    intr = doc.get('camera', {}).get('intrinsics')
    if isinstance(intr, dict):
        for key in Intrinsics.CONFIG_REQUIRED_KEYS:
            intr.setdefault(key, getattr(Intrinsics(), key))
    return doc


def _run_config() -> type:
    from uav_predict.training.config import RunConfig

    return RunConfig


@pytest.mark.parametrize('cls', [SynthConfig, 'RunConfig'])
def test_every_nested_field_error_names_the_full_path(cls: type | str) -> None:
    """A value of the wrong type in any leaf field names that field's full dotted path."""
    cls = _run_config() if cls == 'RunConfig' else cls
    leaves = _leaves(cls)
    assert len(leaves) > 20
    for path, _hint in leaves:
        with pytest.raises(ConfigError) as info:
            from_mapping(cls, _complete(_nest(path, {'not': 'a value'})))
        assert re.search(rf'(^|\s){re.escape(path)}(\[\d+\])?=', str(info.value)), (path, info)


def test_value_errors_raised_in_post_init_get_the_full_path() -> None:
    from uav_predict.training.config import RunConfig

    cases = {'model.observed': 2, 'train.batch_size': 0, 'augment.jump_fraction': 2.0,
             'camera.motion.mode': 'wobble', 'camera.far_m': 5.0, 'checks.outside': 'x'}
    for path, value in cases.items():
        cls = RunConfig if path.split('.')[0] in ('model', 'train', 'augment') else SynthConfig
        with pytest.raises(ConfigError, match=rf'^{re.escape(path)}='):
            from_mapping(cls, _nest(path, value))


@pytest.mark.parametrize(('where', 'field', 'full'), [
    ('', 'a', 'a'), ('camera', 'near_m', 'camera.near_m'),
    ('camera', 'camera.near_m', 'camera.near_m'),
    ('camera.motion', 'camera.motion.mode', 'camera.motion.mode'),
    ('camera.intrinsics', 'fx_px', 'camera.intrinsics.fx_px'),
    ('x.camera', 'camera.near_m', 'x.camera.near_m')])
def test_qualified_name(where: str, field: str, full: str) -> None:
    assert qualified_name(where, field) == full
