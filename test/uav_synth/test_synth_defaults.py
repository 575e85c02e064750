"""The built-in defaults mean what they say: SynthConfig() is config/defaults/synth.yaml."""

from __future__ import annotations

from synth_presets import DEFAULTS, PAPER, paper_config

from uav_common.configuration import load_yaml, to_mapping
from uav_synth.pipeline import SynthConfig


def test_the_dataclass_defaults_are_config_defaults_synth_yaml() -> None:
    from_file = load_yaml(SynthConfig, DEFAULTS)
    assert from_file == SynthConfig()
    assert to_mapping(from_file) == to_mapping(SynthConfig())


def test_the_paper_preset_loads_and_is_the_paper_scene() -> None:
    paper = load_yaml(SynthConfig, PAPER)
    assert paper == paper_config() != SynthConfig()
    assert paper.camera.near_m == 10.0 and paper.camera.far_m == 30.0
    assert paper.camera.motion.mode == 'static' and not paper.trajectory.continuous
    assert paper.trajectory.fps == (10.0, 20.0) and paper.trajectory.speed_mps == (1.0, 8.0)
    assert paper.checks.outside == 'reject' and paper.checks.max_frames == 2000
