"""Errors quote at most ~80 characters of their input."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from uav_common.configuration import from_mapping, load_yaml, require
from uav_common.errors import EXCERPT_CHARS, ConfigError, excerpt


def test_excerpt_keeps_short_values_and_cuts_long_ones() -> None:
    assert excerpt('1,2,3,4') == "'1,2,3,4'"
    assert excerpt(1.5) == '1.5'
    assert excerpt([1, 2]) == '[1, 2]'
    for value in ('x' * 10_000_000, b'y' * 1000, [0.5] * 100_000, {'a': [[[[[1]]]]]},
                  10 ** 5000, [10 ** 5000], '\n' * 500):
        text = excerpt(value)
        assert len(text) <= EXCERPT_CHARS + 3
        assert '\n' not in text
    assert excerpt('x' * 200).endswith('...')


@dataclass(frozen=True)
class _Config:
    name: str = 'a'

    def __post_init__(self) -> None:
        require(len(self.name) < 5, 'name', self.name, 'shorter than 5 characters')


def test_config_errors_quote_a_bounded_excerpt(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r'name=.*is invalid') as info:
        from_mapping(_Config, {'name': 'n' * 1_000_000})
    assert len(str(info.value)) < 200
    with pytest.raises(ConfigError, match='unknown config key') as info:
        from_mapping(_Config, {'k' * 1_000_000: 1})
    assert len(str(info.value)) < 200
    path = tmp_path / 'c.yaml'
    path.write_text('name: ' + 'v' * 1_000_000 + '\n', encoding='utf-8')
    with pytest.raises(ConfigError) as info:
        load_yaml(_Config, path)
    assert len(str(info.value)) < len(str(path)) + 200
