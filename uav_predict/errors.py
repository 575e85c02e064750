"""The exception hierarchy of uav_predict: one base class, one subclass per kind of failure.

Bag errors are :class:`uav_common.errors.BagError`, shared with uav_synth."""

from uav_common.errors import UavTrajError


class UavPredictError(UavTrajError):
    """Base class of every error uav_predict raises on purpose."""


class AnnotationError(UavPredictError, ValueError):
    """A malformed annotation file; the message names the file and line."""


class CheckpointError(UavPredictError):
    """A model checkpoint that is missing, corrupt, truncated, foreign or mismatched."""


class EvaluationError(UavPredictError):
    """An evaluation that cannot produce real figures (for example zero windows)."""
