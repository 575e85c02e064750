"""Short digests that pin outputs (arrays, files) to the bytes a seed gave when they were
written down, for tests of byte-identical results."""

from __future__ import annotations

import hashlib

import numpy as np


def digest(*parts: np.ndarray | bytes | str) -> str:
    """The first 16 hex digits of the sha256 of ``parts`` in order: arrays as their float64
    bytes (C order), strings as UTF-8."""
    h = hashlib.sha256()
    for part in parts:
        if isinstance(part, str):
            part = part.encode()
        elif not isinstance(part, bytes):
            part = np.ascontiguousarray(part, dtype=np.float64).tobytes()
        h.update(part)
    return h.hexdigest()[:16]
