"""ROS 2 topic names checked the way rcl checks them, without rclpy.

:func:`topic_name_problem` says why a name is not a valid topic name (the rules of
``rcl_validate_topic_name`` and ``rmw_validate_full_topic_name``), so that a config naming a
bad topic fails with one line when it is loaded rather than when a node creates a publisher.
:func:`require_topic_name` and :func:`require_topic_names` raise it as the
:class:`~uav_common.configuration.ConfigValueError` of a config field.
"""

from __future__ import annotations

from typing import Any

from uav_common.configuration import ConfigValueError

TOPIC_MAX_LENGTH = 255 - 8
"""Longest fully qualified topic name rmw accepts (``RMW_TOPIC_MAX_NAME_LENGTH``)."""


def topic_name_problem(name: Any, *, absolute: bool = False) -> str | None:
    """Why ``name`` is not a valid ROS 2 topic name, or None if it is.

    The rules of ``rcl_validate_topic_name`` (what rclpy checks when a publisher or
    subscription is created), without needing rclpy: alphanumerics, ``_`` and ``/`` (plus
    a leading ``~`` and ``{substitutions}``), no token starting with a digit, no trailing
    ``/``; and of the expanded full name (``rmw_validate_full_topic_name``): no repeated
    ``/`` and at most :data:`TOPIC_MAX_LENGTH` characters.

    Args:
        name: The name to check.
        absolute: Also require a leading ``/``.
    """
    if not isinstance(name, str):
        return 'a topic name must be a string'
    if not name:
        return 'topic name must not be empty'
    if absolute and not name.startswith('/'):
        return "topic name must be absolute (start with '/')"
    if name[0].isdigit() and name[0].isascii():
        return 'topic name token must not start with a number'
    if name.endswith('/'):
        return "topic name must not end with '/'"
    in_brace = False
    for i, char in enumerate(name):
        if char.isascii() and char.isalnum():
            if char.isdigit() and in_brace and name[i - 1] == '{':
                return 'substitution name must not start with a number'
        elif char in '_/':
            if char == '/' and in_brace:
                return "substitution name must not contain '/'"
        elif char == '~':
            if i != 0:
                return "topic name must not have '~' unless it is the first character"
        elif char == '{':
            if in_brace:
                return 'topic name must not nest substitutions {}'
            in_brace = True
        elif char == '}':
            if not in_brace:
                return "topic name must not have an unmatched '}'"
            in_brace = False
        else:
            return (f'topic name must not contain {char!r} (only alphanumerics, "_", "/", a '
                    'leading "~" and {substitutions})')
    if in_brace:
        return "topic name must not have an unmatched '{'"
    for i, char in enumerate(name[:-1]):
        nxt = name[i + 1]
        if char == '/' and nxt.isdigit():
            return 'topic name token must not start with a number'
        if i == 0 and char == '~' and nxt != '/':
            return "topic name must not have a '~' that is not followed by '/'"
    if '//' in name:
        return "topic name must not contain repeated '/'"
    expanded = len(name) + (0 if name.startswith('/') else 1)
    if expanded > TOPIC_MAX_LENGTH:
        return f'topic name must not be longer than {TOPIC_MAX_LENGTH} characters'
    return None


def require_topic_name(name: Any, field: str, *, absolute: bool = False) -> None:
    """Raise ConfigError naming ``field`` unless ``name`` is a valid ROS 2 topic name."""
    problem = topic_name_problem(name, absolute=absolute)
    if problem is not None:
        raise ConfigValueError(field, name, f'a valid ROS 2 topic name ({problem})')


def require_topic_names(names: Any, field: str, *, absolute: bool = False) -> None:
    """:func:`require_topic_name` for each of ``names`` (errors name ``field[i]``)."""
    for i, name in enumerate(names):
        require_topic_name(name, f'{field}[{i}]', absolute=absolute)
