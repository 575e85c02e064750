"""The errors shared by uav_synth and uav_predict: one base class for every error either package
raises on purpose, the configuration and bag errors both raise, and :func:`excerpt`."""


class UavTrajError(Exception):
    """Base class of every error uav_synth and uav_predict raise on purpose (the command lines
    print these as one line)."""


class ConfigError(UavTrajError, ValueError):
    """An invalid configuration value or an unknown configuration key."""


class BagError(UavTrajError):
    """A bag without the expected topic or type, an empty bag, or an unreadable one."""


#: Characters of input text an error message quotes at most (see :func:`excerpt`).
EXCERPT_CHARS = 80


def excerpt(value: object, limit: int = EXCERPT_CHARS) -> str:
    """``repr(value)`` for an error message, cut to ``limit`` characters plus ``...``.

    Input text of any length (a 200 MB line, a huge JSON list) may be quoted in a one-line
    error without flooding the terminal: strings and bytes are sliced before ``repr``, other
    objects are rendered with :mod:`reprlib` (bounded work), and the result never exceeds
    ``limit + 3`` characters.
    """
    import reprlib

    if isinstance(value, str | bytes | bytearray):
        text, cut = repr(value[:limit]), len(value) > limit
    else:
        short = reprlib.Repr()
        short.maxlevel, short.maxstring, short.maxother, short.maxlong = 3, limit, limit, limit
        short.maxlist = short.maxtuple = short.maxdict = short.maxset = 8
        try:
            text, cut = short.repr(value), False
        except ValueError:  # an int too long to print (sys.get_int_max_str_digits)
            text, cut = f'<{type(value).__name__}>', True
    if len(text) > limit:
        text, cut = text[:limit], True
    return f'{text}...' if cut else text
