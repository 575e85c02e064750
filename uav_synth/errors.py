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
