"""The synthesis presets of config/ for tests: the paper's settings and the shipped defaults.

Tests that check the paper's scenes (rest-to-rest, static camera, 10-20 fps) load the paper
preset explicitly: the built-in defaults are the shipped recipe (config/defaults/synth.yaml).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from uav_common.configuration import from_mapping, read_yaml
from uav_synth.pipeline import SynthConfig
from uav_synth.scene_config import CameraConfig, TrajectoryConfig

CONFIG = Path(__file__).resolve().parents[1] / 'config'
PAPER = CONFIG / 'paper' / 'synth.yaml'
DEFAULTS = CONFIG / 'defaults' / 'synth.yaml'


def _merged(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _merged(out[key], value)
        else:
            out[key] = value
    return out


def paper_config(**sections: Any) -> SynthConfig:
    """config/paper/synth.yaml with ``sections`` (nested mappings) laid over it."""
    return from_mapping(SynthConfig, _merged(read_yaml(PAPER), sections))


def paper_camera(overrides: Mapping[str, Any] | None = None) -> CameraConfig:
    """The paper preset's ``camera`` section with ``overrides`` laid over it."""
    return from_mapping(CameraConfig, _merged(read_yaml(PAPER)['camera'], overrides or {}),
                        where='camera')


def paper_trajectory(overrides: Mapping[str, Any] | None = None) -> TrajectoryConfig:
    """The paper preset's ``trajectory`` section with ``overrides`` laid over it."""
    return from_mapping(TrajectoryConfig,
                        _merged(read_yaml(PAPER)['trajectory'], overrides or {}),
                        where='trajectory')


def paper_yaml(path: Path, **sections: Any) -> Path:
    """Write config/paper/synth.yaml with ``sections`` laid over it to ``path``."""
    path.write_text(yaml.safe_dump(_merged(read_yaml(PAPER), sections)), encoding='utf-8')
    return path


def paper_parameters() -> list[tuple[str, Any]]:
    """The paper preset as ``(dotted name, value)`` generator-node parameters (null values,
    which ROS parameters cannot hold, left at their defaults)."""

    def flatten(mapping: Mapping[str, Any], prefix: str = '') -> list[tuple[str, Any]]:
        out: list[tuple[str, Any]] = []
        for key, value in mapping.items():
            if isinstance(value, Mapping):
                out += flatten(value, f'{prefix}{key}.')
            elif value is not None:
                out.append((f'{prefix}{key}', value))
        return out

    return flatten(read_yaml(PAPER))
