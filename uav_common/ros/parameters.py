"""Frozen config dataclasses <-> flat ROS 2 parameters, for every node of the project.

Every leaf field of a (nested) dataclass becomes a parameter named by its dotted path
(``camera.near_m``); ranges and other tuples become array parameters.
:func:`declare_config_parameters` declares them with the dataclass defaults,
:func:`config_from_values` loads values back through
:func:`uav_common.configuration.from_mapping` (so the dataclass validates them), and
:func:`check_parameter_value` checks one incoming value against the field's type. Nested
dataclass fields whose default is None (optional sections) are not exposed.

Parameters are declared with dynamic typing so that a wrong type reaches the node's
set-parameters callback (which names the field and the expected type) instead of rclpy's
generic message. A field declared with :func:`uav_common.configuration.ranged` carries its
range in the descriptor (an ``IntegerRange`` or ``FloatingPointRange``).
"""

from __future__ import annotations

import array
import dataclasses
import types
import typing
from collections.abc import Iterable, Mapping
from typing import Any, TypeVar

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor

from uav_common.configuration import ConfigValueError, Range, field_range, from_mapping
from uav_common.errors import ConfigError

T = TypeVar('T')


@dataclasses.dataclass(frozen=True)
class ParameterSpec:
    """One leaf field of a config dataclass exposed as a ROS parameter.

    Attributes:
        name: Dotted parameter name (``camera.near_m``).
        hint: The field's type annotation.
        default: The default as a ROS parameter value (tuples as lists).
        description: The field's line from the dataclass docstring, if any.
        bounds: The field's range (:func:`uav_common.configuration.ranged`), or None.
    """

    name: str
    hint: Any
    default: Any
    description: str
    bounds: Range | None = None


def _optional_dataclass(hint: Any) -> type | None:
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        return hint
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        for arg in typing.get_args(hint):
            if dataclasses.is_dataclass(arg) and isinstance(arg, type):
                return arg
    return None


def _docstring_attributes(cls: type) -> dict[str, str]:
    """``{field: description}`` from a Google-style ``Attributes:`` section."""
    out: dict[str, str] = {}
    current = None
    in_section = False
    for raw in (cls.__doc__ or '').splitlines():
        line = raw.strip()
        if line == 'Attributes:':
            in_section = True
            continue
        if not in_section:
            continue
        if not line:
            if out:
                break
            continue
        name, sep, text = line.partition(':')
        if sep and name.isidentifier() and raw.startswith(' ' * 8) and not \
                raw.startswith(' ' * 12):
            current = name
            out[name] = text.strip()
        elif current is not None:
            out[current] += ' ' + line
    return out


def _ros_value(value: Any, hint: Any) -> Any:
    if isinstance(value, tuple | list):
        return [_ros_value(v, None) for v in value]
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def parameter_specs(cls: type, *, prefix: str = '') -> list[ParameterSpec]:
    """The leaf fields of dataclass ``cls`` (recursively), with their defaults."""
    hints = typing.get_type_hints(cls)
    docs = _docstring_attributes(cls)
    default_obj = cls()
    specs: list[ParameterSpec] = []
    for f in dataclasses.fields(cls):
        name = f'{prefix}{f.name}'
        value = getattr(default_obj, f.name)
        sub = _optional_dataclass(hints[f.name])
        if sub is not None:
            if value is not None:
                specs += parameter_specs(sub, prefix=f'{name}.')
            continue  # optional section without a default: not a ROS parameter
        found = field_range(f)
        specs.append(ParameterSpec(name, hints[f.name], _ros_value(value, hints[f.name]),
                                   docs.get(f.name, ''), found[0] if found else None))
    return specs


def _type_name(hint: Any) -> str:
    return getattr(hint, '__name__', None) or str(hint).replace('typing.', '')


def _check_scalar(value: Any, hint: Any) -> Any:
    """``value`` coerced to the scalar type ``hint``, or raise TypeError."""
    if hint is Any or hint is None:
        return value
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        for arg in typing.get_args(hint):
            if arg is type(None) and value is None:
                return None
            try:
                return _check_scalar(value, arg)
            except TypeError:
                continue
        raise TypeError
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise TypeError
    if hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise TypeError
    if hint is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
        raise TypeError
    if hint is str:
        if isinstance(value, str):
            return value
        raise TypeError
    if typing.get_origin(hint) is typing.Literal:
        if value in typing.get_args(hint):
            return value
        raise TypeError
    return value  # an annotation this module does not know: the dataclass validates it


def check_parameter_value(spec: ParameterSpec, value: Any) -> Any:
    """``value`` checked against ``spec``'s field type; tuples for array fields.

    Raises:
        ConfigError: Naming the parameter, the value and the expected type.
    """
    hint = spec.hint
    if isinstance(value, array.array | np.ndarray):
        value = list(value)
    origin = typing.get_origin(hint)
    try:
        if origin is tuple:
            if not isinstance(value, list | tuple):
                raise TypeError
            args = typing.get_args(hint)
            if len(args) == 2 and args[1] is Ellipsis:
                return tuple(_check_scalar(v, args[0]) for v in value)
            if len(value) != len(args):
                msg = (f'parameter {spec.name}={value!r} must have {len(args)} elements '
                       f'({_type_name(hint)})')
                raise ConfigError(msg)
            return tuple(_check_scalar(v, a) for v, a in zip(value, args, strict=True))
        return _check_scalar(value, hint)
    except TypeError:
        msg = f'parameter {spec.name}={value!r} has the wrong type: expected {_type_name(hint)}'
        raise ConfigError(msg) from None


def _nest(flat: Mapping[str, Any]) -> dict[str, Any]:
    nested: dict[str, Any] = {}
    for name, value in flat.items():
        parts = name.split('.')
        node = nested
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return nested


def config_from_values(cls: type[T], specs: Iterable[ParameterSpec],
                       values: Mapping[str, Any], *, prefix: str = '') -> T:
    """Build ``cls`` from ``{parameter name: value}`` (missing names keep their defaults).

    Args:
        cls: The config dataclass.
        specs: Its parameter specs (names with ``prefix``).
        values: Values by full parameter name; names not in ``specs`` are ignored.
        prefix: Stripped from the names before they are matched to fields.

    Raises:
        ConfigError: On a wrong type or a value the dataclass rejects.
    """
    by_name = {spec.name: spec for spec in specs}
    flat = {name.removeprefix(prefix): check_parameter_value(by_name[name], value)
            for name, value in values.items() if name in by_name}
    return from_mapping(cls, _nest(flat))


def declare_config_parameters(node: Any, cls: type, *, prefix: str = '',
                              read_only: Iterable[str] = (),
                              descriptions: Mapping[str, str] | None = None
                              ) -> list[ParameterSpec]:
    """Declare every leaf field of ``cls`` on ``node`` (dynamic typing; see module docstring).

    Args:
        node: An ``rclpy.node.Node``.
        cls: The config dataclass.
        prefix: Prepended to every parameter name (``'tracker.'``).
        read_only: Names (without prefix) that cannot change after start-up.
        descriptions: Overrides of the docstring descriptions, by name without prefix.

    Returns:
        The specs, with prefixed names.
    """
    from rclpy.exceptions import InvalidParameterValueException

    read_only = set(read_only)
    descriptions = descriptions or {}
    specs = []
    for spec in parameter_specs(cls):
        full = dataclasses.replace(spec, name=f'{prefix}{spec.name}',
                                   description=descriptions.get(spec.name, spec.description))
        descriptor = ParameterDescriptor(
            description=f'{full.description} ({_type_name(spec.hint)})'.strip(),
            dynamic_typing=True, read_only=spec.name in read_only)
        if spec.bounds is not None:
            _describe_range(descriptor, spec.bounds, integer=spec.hint is int)
        try:
            node.declare_parameter(full.name, full.default, descriptor)
        except InvalidParameterValueException as exc:
            # an override outside the descriptor's range: the same one-line error as the
            # dataclass gives, not rclpy's exception
            assert spec.bounds is not None
            overrides = getattr(node, '_parameter_overrides', {})  # rclpy has no getter
            value = overrides[full.name].value if full.name in overrides else exc
            raise ConfigValueError(full.name, value,
                                   spec.bounds.describe(integer=spec.hint is int)) from None
        specs.append(full)
    return specs


def _describe_range(descriptor: ParameterDescriptor, bounds: Range, *, integer: bool) -> None:
    """Put ``bounds`` into ``descriptor`` (``ros2 param describe`` shows it; rclpy refuses a
    value of the field's type outside it). A range with 0 as the off value starts at 0, and
    an open lower end is given closed: the config dataclass refuses those values itself."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange

    low = 0.0 if bounds.zero_off else bounds.low
    if integer:
        descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(bounds.high),
                                                 step=0)]
    else:
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float(low), to_value=float(bounds.high), step=0.0)]


def current_values(node: Any, specs: Iterable[ParameterSpec]) -> dict[str, Any]:
    """``{name: value}`` of the declared parameters of ``specs`` on ``node``."""
    return {spec.name: node.get_parameter(spec.name).value for spec in specs}
