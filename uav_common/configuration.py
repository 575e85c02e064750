"""Loading frozen configuration dataclasses from YAML or plain mappings.

Defaults live once, in the dataclasses themselves (validated in ``__post_init__``); YAML files
and ROS parameters are loaded into the same classes through :func:`from_mapping`, which rejects
unknown keys by name and builds nested dataclasses recursively.

Config files are untrusted input: every problem with one (not UTF-8, not YAML, nested too
deeply, a section of the wrong type, a value of the wrong type, a value the dataclass rejects)
is a one-line :class:`~uav_common.errors.ConfigError` naming the full dotted path of the field
(``camera.intrinsics.fx_px``, ``trajectory.fps[0]``). Before a dataclass is built, every value
is checked against the field's annotation: ``bool`` fields take only true/false, ``int`` and
``float`` fields take numbers but never booleans (YAML ``true`` is not 1), ``str`` fields take
strings, ``tuple[...]`` fields take lists of the right length and element types, and nested
dataclass fields take mappings. A dataclass may list in ``CONFIG_REQUIRED_KEYS`` the keys a
mapping must give (for a block whose defaults would be meaningless when mixed with explicit
values, such as explicit camera intrinsics). A numeric field declared with :func:`ranged`
keeps its range beside its default: :func:`require_ranges` checks it in ``__post_init__``, and
the ROS parameter declaration puts it into the parameter's descriptor.
"""

from __future__ import annotations

import dataclasses
import reprlib
import sys
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

from uav_common.errors import ConfigError

T = TypeVar('T')

_REPR = reprlib.Repr()
_REPR.maxlevel = 3
_REPR.maxstring = 60
_REPR.maxother = 60
_REPR.maxlong = 40


def short_repr(value: Any) -> str:
    """``repr(value)`` on one line and of bounded length (for error messages about
    untrusted values, which may be huge or deeply nested)."""
    try:
        text = _REPR.repr(value)
    except ValueError:  # an int too long to print (sys.get_int_max_str_digits)
        return f'<{type(value).__name__} too long to print>'
    return ' '.join(text.split()) if '\n' in text else text


class ConfigValueError(ConfigError):
    """A config value that fails a check; ``field`` is its (dotted) name.

    The message is ``<field>=<value> is invalid: must be <expectation>``.
    """

    def __init__(self, field: str, value: Any, expectation: str) -> None:
        self.field = field
        self.value = value
        self.expectation = expectation
        super().__init__(f'{field}={short_repr(value)} is invalid: must be {expectation}')

    def __reduce__(self) -> tuple[Any, ...]:
        return type(self), (self.field, self.value, self.expectation)


def qualified_name(where: str, field: str) -> str:
    """``field`` as a full dotted path below ``where``.

    Fields that already start with the end of ``where`` keep it once: ``('camera', 'near_m')``
    and ``('camera', 'camera.near_m')`` both give ``camera.near_m``; ``('camera.intrinsics',
    'fx_px')`` gives ``camera.intrinsics.fx_px``.
    """
    if not where:
        return field
    outer = where.split('.')
    inner = field.split('.')
    for k in range(min(len(outer), len(inner)), 0, -1):
        if outer[-k:] == inner[:k]:
            return '.'.join(outer[:-k] + inner)
    return f'{where}.{field}'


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


def _allows_none(annotation: Any) -> bool:
    return annotation is None or annotation is type(None) or (
        typing.get_origin(annotation) in (typing.Union, types.UnionType)
        and type(None) in typing.get_args(annotation))


def _describe(hint: Any, *, plural: bool = False) -> str:
    """What a value of annotation ``hint`` is, in words (``a number``, ``true or false``)."""
    names = {bool: ('true or false', 'true/false values'), int: ('an integer', 'integers'),
             float: ('a number', 'numbers'), str: ('a string', 'strings'),
             type(None): ('null', 'nulls')}
    if hint in names:
        return names[hint][plural]
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        return ' or '.join(_describe(a) for a in typing.get_args(hint))
    if origin is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return f'a list of {_describe(args[0], plural=True)}'
        if len(set(args)) == 1:
            return f'a list of {len(args)} {_describe(args[0], plural=True)}'
        return f'a list of {len(args)} values ({", ".join(_describe(a) for a in args)})'
    if origin is typing.Literal:
        return 'one of ' + ', '.join(repr(a) for a in typing.get_args(hint))
    return getattr(hint, '__name__', str(hint))


def check_type(value: Any, hint: Any, field: str) -> Any:
    """``value`` checked against the field annotation ``hint`` (lists become tuples).

    Booleans are not numbers here. Annotations this function does not know (``Any``, classes)
    pass the value through; the dataclass validates it.

    Raises:
        ConfigValueError: Naming ``field`` (or ``field[i]`` for an element of a list).
    """
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return check_type(value, arg, field)
            except ConfigValueError:
                continue
        raise ConfigValueError(field, value, _describe(hint))
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list | tuple):
            raise ConfigValueError(field, value, _describe(hint))
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(check_type(v, args[0], f'{field}[{i}]') for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigValueError(field, value, _describe(hint))
        return tuple(check_type(v, a, f'{field}[{i}]')
                     for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if origin is typing.Literal:
        if not any(value == a and type(value) is type(a) for a in typing.get_args(hint)):
            raise ConfigValueError(field, value, _describe(hint))
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigValueError(field, value, 'true or false')
    elif hint is int:
        if isinstance(value, bool) or not (
                isinstance(value, int) or (isinstance(value, float) and value.is_integer())):
            raise ConfigValueError(field, value, 'an integer (not true/false)'
                                   if isinstance(value, bool) else 'an integer')
    elif hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigValueError(field, value, 'a number (not true/false)'
                                   if isinstance(value, bool) else 'a number')
        if isinstance(value, int) and abs(value) > sys.float_info.max:
            raise ConfigValueError(field, value, 'a number within the float range')
    elif hint is str and not isinstance(value, str):
        raise ConfigValueError(field, value, 'a string')
    return value


def _check_keys(cls: type, data: Mapping[str, Any], where: str) -> None:
    """Refuse a key ``cls`` has no field for, and a missing ``CONFIG_REQUIRED_KEYS`` key."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    prefix = f'{where}.' if where else ''
    unknown = sorted((k for k in data if not isinstance(k, str) or k not in fields), key=str)
    if unknown:
        names = ', '.join(f'{prefix}{k}' if isinstance(k, str) and k.isidentifier()
                          and len(k) <= 80 else short_repr(k) for k in unknown[:20])
        more = f' and {len(unknown) - 20} more' if len(unknown) > 20 else ''
        msg = f'unknown config key(s): {names}{more} (known: {", ".join(sorted(fields))})'
        raise ConfigError(msg)
    required = getattr(cls, 'CONFIG_REQUIRED_KEYS', ())
    missing = [k for k in required if k not in data]
    if missing:
        msg = (f'config section {where or "<root>"!r} is incomplete: missing '
               f'{", ".join(prefix + k for k in missing)} (give all of {", ".join(required)})')
        raise ConfigError(msg)


def _field_value(hint: Any, value: Any, path: str) -> Any:
    """``value`` checked against the field's annotation ``hint``; a mapping for a nested
    dataclass field built into that dataclass (:func:`from_mapping`)."""
    sub = _dataclass_type(hint)
    if sub is None:
        return check_type(value, hint, path)
    if value is None and _allows_none(hint):
        return None
    if isinstance(value, sub):
        return value
    if value is None or isinstance(value, Mapping):
        # An empty YAML section (``camera:``) is null: the section's defaults.
        return from_mapping(sub, value, where=path)
    msg = (f'config section {path!r} must be a mapping, got '
           f'{type(value).__name__}: {short_repr(value)}')
    raise ConfigError(msg)


def from_mapping(cls: type[T], data: Mapping[str, Any] | None, *, where: str = '') -> T:
    """Build dataclass ``cls`` from ``data``, recursing into nested dataclass fields.

    Args:
        cls: A (frozen) dataclass type.
        data: Field values; missing fields keep their defaults (except the keys the class
            lists in ``CONFIG_REQUIRED_KEYS``, which must be given).
        where: Dotted prefix of this mapping in the enclosing document, for error messages.

    Raises:
        ConfigError: On an unknown key, a missing required key, a section that is not a
            mapping, a value of the wrong type, or any validation error raised by the
            dataclass itself; always naming the full dotted path of the field.
    """
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        msg = (f'config section {where or "<root>"!r} must be a mapping, got '
               f'{type(data).__name__}')
        raise ConfigError(msg)
    hints = typing.get_type_hints(cls)
    _check_keys(cls, data, where)
    prefix = f'{where}.' if where else ''
    kwargs = {key: _field_value(hints[key], value, f'{prefix}{key}')
              for key, value in data.items()}
    try:
        return cls(**kwargs)
    except ConfigValueError as exc:
        full = qualified_name(where, exc.field)
        if full == exc.field:
            raise
        raise ConfigValueError(full, exc.value, exc.expectation) from exc
    except ConfigError:
        raise
    except (TypeError, ValueError, ArithmeticError) as exc:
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


def read_yaml(path: str | Path, *, kind: str = 'config file') -> Any:
    """The YAML document in file ``path`` (safe loader); ``kind`` names the file in errors.

    Raises:
        ConfigError: If the file is missing or unreadable, not UTF-8 text, not YAML (one
            document), or nested too deeply to parse.
    """
    from uav_common.files import read_text_file

    text = read_text_file(path, what=kind, error=ConfigError)
    try:
        return yaml.safe_load(text)
    except RecursionError as exc:
        msg = f'{kind} {path} is nested too deeply to parse'
        raise ConfigError(msg) from exc
    except yaml.YAMLError as exc:
        detail = ' '.join(str(exc).split())
        msg = f'{kind} {path} is not valid YAML: {detail}'
        raise ConfigError(msg) from exc
    except (ValueError, TypeError, OverflowError) as exc:
        # Constructor errors outside PyYAML's own hierarchy, e.g. an impossible date
        # (2020-13-45 is resolved as a timestamp).
        msg = f'{kind} {path} is not valid YAML: {exc}'
        raise ConfigError(msg) from exc


def load_yaml(cls: type[T], path: str | Path, *, section: str | None = None) -> T:
    """Load dataclass ``cls`` from a YAML file (optionally one top-level section of it).

    Raises:
        ConfigError: If the file is missing, not UTF-8, not YAML, or its values are invalid
            (see the module docstring).
    """
    path = Path(path)
    data = read_yaml(path)
    where = ''
    if section is not None and isinstance(data, Mapping):
        data = data.get(section, {})
        where = section
    try:
        return from_mapping(cls, data, where=where)
    except ConfigError as exc:
        msg = f'{path}: {exc}'
        raise ConfigError(msg) from exc


# --- numeric ranges -----------------------------------------------------------------------------

#: Key of a :class:`Range` in a dataclass field's ``metadata`` (see :func:`ranged`).
RANGE_KEY = 'uav_range'


def _number_text(value: float) -> str:
    if isinstance(value, int) or (value.is_integer() and abs(value) < 1e15):
        return str(int(value))
    return repr(value)


@dataclasses.dataclass(frozen=True)
class Range:
    """The values a numeric config field accepts.

    ``low <= value <= high`` (``low < value`` when ``low_open``), and also exactly 0 when
    ``zero_off`` (0 switches the feature off). Upper bounds keep what a value sizes (arrays,
    queues, messages, timer periods) bounded, so a configuration that passes never allocates
    without limit. The value must be finite; an integer field takes only integers, a float
    field integers or floats, never booleans.

    Attributes:
        low: Smallest value (or the open lower end, see ``low_open``).
        high: Largest value.
        low_open: ``low`` itself is not allowed.
        zero_off: 0 is allowed besides the range.
        unit: What the number counts (``seconds``), for the error message; '' for none.
    """

    low: float
    high: float
    low_open: bool = False
    zero_off: bool = False
    unit: str = ''

    def admits(self, value: Any, *, integer: bool) -> bool:
        """Whether ``value`` is of the field's kind and in range."""
        if isinstance(value, bool) or not isinstance(value, int if integer else int | float):
            return False
        if isinstance(value, float) and not (value == value and abs(value) != float('inf')):
            return False
        if self.zero_off and value == 0:
            return True
        above = value > self.low if self.low_open else value >= self.low
        return above and value <= self.high

    def describe(self, *, integer: bool) -> str:
        """The expectation in words: ``an integer in 1..1000``, ``a number of seconds in
        (0, 3600]``, ``0 (off) or a number in [0.01, 3600]``."""
        low, high = _number_text(self.low), _number_text(self.high)
        kind = 'an integer' if integer else 'a number'
        if self.unit:
            kind += f' of {self.unit}'
        if integer:
            interval = f'{low}..{high}'
        else:
            interval = f'{"(" if self.low_open else "["}{low}, {high}]'
        return f'{"0 (off) or " if self.zero_off else ""}{kind} in {interval}'


def ranged(default: int | float, low: float, high: float, *, low_open: bool = False,
           zero_off: bool = False, unit: str = '') -> Any:
    """A dataclass ``field`` with ``default`` and a :class:`Range` in its metadata.

    The field is an integer field when ``default`` is an int, else a float field;
    :func:`require_ranges` checks it, and the ROS parameter declaration publishes the range
    in the parameter's descriptor.
    """
    if not low <= default <= high and not (zero_off and default == 0):
        msg = f'default {default} outside its own range {low}..{high}'
        raise ValueError(msg)
    bounds = Range(low, high, low_open, zero_off, unit)
    return dataclasses.field(default=default, metadata={RANGE_KEY: bounds})


def field_range(field: dataclasses.Field) -> tuple[Range, bool] | None:
    """``(range, integer field)`` of a field declared with :func:`ranged`, or None."""
    bounds = field.metadata.get(RANGE_KEY)
    if bounds is None:
        return None
    default = field.default
    return bounds, isinstance(default, int) and not isinstance(default, bool)


def require_ranges(obj: Any) -> None:
    """Check every :func:`ranged` field of dataclass instance ``obj`` (for ``__post_init__``).

    Raises:
        ConfigValueError: For the first field out of its range, naming the field, its value
            and the range.
    """
    for f in dataclasses.fields(obj):
        found = field_range(f)
        if found is None:
            continue
        bounds, integer = found
        value = getattr(obj, f.name)
        require(bounds.admits(value, integer=integer), f.name, value,
                bounds.describe(integer=integer))


def require(condition: bool, field: str, value: Any, expectation: str) -> None:
    """Raise ConfigError naming ``field`` and ``value`` unless ``condition`` holds.

    For use in ``__post_init__``: ``require(self.far_m > self.near_m, 'far_m', self.far_m,
    f'greater than near_m={self.near_m}')``. :func:`from_mapping` extends ``field`` to the
    full dotted path of the dataclass in the document.
    """
    if not condition:
        raise ConfigValueError(field, value, expectation)
