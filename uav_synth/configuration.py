"""Loading frozen configuration dataclasses from YAML or plain mappings.

Defaults live once, in the dataclasses themselves (validated in ``__post_init__``); YAML files
and ROS parameters are loaded into the same classes through :func:`from_mapping`, which rejects
unknown keys by name and builds nested dataclasses recursively.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

from uav_synth.errors import ConfigError

T = TypeVar('T')


def _dataclass_type(annotation: Any) -> type | None:
    """The dataclass inside ``annotation`` (also ``X | None``), or None."""
    if dataclasses.is_dataclass(annotation) and isinstance(annotation, type):
        return annotation
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(annotation):
            found = _dataclass_type(arg)
            if found is not None:
                return found
    return None


def from_mapping(cls: type[T], data: Mapping[str, Any] | None, *, where: str = '') -> T:
    """Build dataclass ``cls`` from ``data``, recursing into nested dataclass fields.

    Args:
        cls: A (frozen) dataclass type.
        data: Field values; missing fields keep their defaults.
        where: Dotted prefix of this mapping in the enclosing document, for error messages.

    Raises:
        ConfigError: On an unknown key, a wrong type for a nested section, or any
            validation error raised by the dataclass itself.
    """
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        msg = f'config section {where or "<root>"!r} must be a mapping, got {type(data).__name__}'
        raise ConfigError(msg)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        prefix = f'{where}.' if where else ''
        names = ', '.join(f'{prefix}{k}' for k in unknown)
        msg = f'unknown config key(s): {names} (known: {", ".join(sorted(fields))})'
        raise ConfigError(msg)
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        sub = _dataclass_type(hints[key])
        path = f'{where}.{key}' if where else key
        if sub is not None and (value is None or isinstance(value, Mapping)):
            kwargs[key] = None if value is None else from_mapping(sub, value, where=path)
        elif isinstance(value, list):
            kwargs[key] = tuple(value)
        else:
            kwargs[key] = value
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        msg = f'invalid config {where or cls.__name__}: {exc}'
        raise ConfigError(msg) from exc


def to_mapping(obj: Any) -> dict[str, Any]:
    """A dataclass as a plain, YAML-serialisable dict (tuples become lists)."""

    def plain(value: Any) -> Any:
        if isinstance(value, tuple | list):
            return [plain(v) for v in value]
        if isinstance(value, dict):
            return {k: plain(v) for k, v in value.items()}
        return value

    return plain(dataclasses.asdict(obj))


def load_yaml(cls: type[T], path: str | Path, *, section: str | None = None) -> T:
    """Load dataclass ``cls`` from a YAML file (optionally one top-level section of it).

    Raises:
        ConfigError: If the file is missing, not YAML, or its values are invalid.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding='utf-8')
    except OSError as exc:
        msg = f'cannot read config file {path}: {exc.strerror or exc}'
        raise ConfigError(msg) from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        msg = f'config file {path} is not valid YAML: {exc}'
        raise ConfigError(msg) from exc
    if section is not None and isinstance(data, Mapping):
        data = data.get(section, {})
    try:
        return from_mapping(cls, data)
    except ConfigError as exc:
        msg = f'{path}: {exc}'
        raise ConfigError(msg) from exc


def require(condition: bool, field: str, value: Any, expectation: str) -> None:
    """Raise ConfigError naming ``field`` and ``value`` unless ``condition`` holds.

    For use in ``__post_init__``: ``require(self.far_m > self.near_m, 'far_m', self.far_m,
    f'greater than near_m={self.near_m}')``.
    """
    if not condition:
        msg = f'{field}={value!r} is invalid: must be {expectation}'
        raise ConfigError(msg)
