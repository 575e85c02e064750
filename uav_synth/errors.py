"""The exception hierarchy of uav_synth: one base class, one subclass per kind of failure."""


class UavSynthError(Exception):
    """Base class of every error uav_synth raises on purpose."""


class ConfigError(UavSynthError, ValueError):
    """An invalid configuration value or an unknown configuration key."""


class InfeasibleError(UavSynthError):
    """A trajectory problem without a solution (constraints contradict each other)."""


class SolverError(UavSynthError):
    """A numerical solver failed on a problem that should have a solution."""


class DatasetFormatError(UavSynthError, ValueError):
    """A dataset on disk that is truncated, corrupt or not a uav_synth dataset."""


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
