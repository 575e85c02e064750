"""The exception hierarchy of uav_predict: one base class, one subclass per kind of failure."""


class UavPredictError(Exception):
    """Base class of every error uav_predict raises on purpose."""


class AnnotationError(UavPredictError, ValueError):
    """A malformed annotation file; the message names the file and line."""


class CheckpointError(UavPredictError):
    """A model checkpoint that is missing, corrupt, truncated, foreign or mismatched."""


class BagError(UavPredictError):
    """A bag without the expected topic or type, an empty bag, or an unreadable one."""


class EvaluationError(UavPredictError):
    """An evaluation that cannot produce real figures (for example zero windows)."""
