"""The exception hierarchy of uav_synth: one base class, one subclass per kind of failure.

Configuration errors are :class:`uav_common.errors.ConfigError`, shared with uav_predict."""

from uav_common.errors import UavTrajError


class UavSynthError(UavTrajError):
    """Base class of every error uav_synth raises on purpose."""


class InfeasibleError(UavSynthError):
    """A trajectory problem without a solution (constraints contradict each other)."""


class SolverError(UavSynthError):
    """A numerical solver failed on a problem that should have a solution."""


class DatasetFormatError(UavSynthError, ValueError):
    """A dataset on disk that is truncated, corrupt or not a uav_synth dataset."""
