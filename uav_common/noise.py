"""Random processes both packages draw: the stationary AR(1) series of label errors (the
training augmentation's correlated label noise, :mod:`uav_predict.data.augment`, and the
``detected`` label style's drift, :mod:`uav_synth.label_styles`)."""

from __future__ import annotations

import numpy as np


def ar1_filter(white: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """``[W, L, D]`` stationary AR(1) processes of unit variance from unit white noise.

    ``x[0] = e[0]``, ``x[t] = phi x[t-1] + sqrt(1 - phi^2) e[t]``, with ``phi [W]`` per window
    (0 = white), so the lag-``k`` correlation is ``phi ** k``. With one ``phi`` for every
    window (a label style's long series) scipy's ``lfilter`` runs the same recurrence in C,
    the same numbers bit for bit and about 100 times faster at 3,000 frames; otherwise a loop
    over the frames, each step vectorised over the windows (the augmentation's short windows,
    a ``phi`` each).
    """
    out = np.array(white, copy=True)
    gain = np.sqrt(1.0 - phi ** 2)[:, None].astype(out.dtype)  # [W, 1]
    phi = phi[:, None].astype(out.dtype)
    if out.shape[1] > 1 and np.all(phi == phi[0]):
        from scipy.signal import lfilter

        out[:, 1:] *= gain[0]
        one = np.ones(1, dtype=out.dtype)
        return np.asarray(lfilter(one, np.concatenate([one, -phi[0]]), out, axis=1),
                          dtype=out.dtype)
    for t in range(1, out.shape[1]):
        out[:, t] = phi * out[:, t - 1] + gain * white[:, t]
    return out
