"""Self-scoring of a tracker step: its points scored and its forecasts combined in rounds
(:class:`RoundsMixin`, part of :class:`~uav_predict.self_scoring.online.SelfScoring`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from uav_predict.predictors.base import Prediction


class RoundsMixin:
    """:meth:`score_rounds` and :meth:`observe_rounds` over :meth:`observe` and
    :meth:`combine` (those of :class:`~uav_predict.self_scoring.online.SelfScoring`)."""

    def observe(self, track_ids: Sequence[int], cameras: Sequence[str],
                indices: Sequence[int], uv_px: np.ndarray) -> None:
        raise NotImplementedError

    def combine(self, track_ids: Sequence[int], cameras: Sequence[str],
                indices: Sequence[int], model: Prediction, kalman: Prediction,
                context: np.ndarray | None = None) -> Prediction:
        raise NotImplementedError

    def score_rounds(self, rounds: Sequence[np.ndarray], track_ids: Sequence[int],
                     cameras: Sequence[str], indices: np.ndarray, uv_px: np.ndarray,
                     ready: np.ndarray, model: Prediction, kalman: Prediction | None,
                     context: np.ndarray | None = None
                     ) -> list[tuple[np.ndarray, Prediction]]:
        """:meth:`observe` the ``P`` points of one tracker step and :meth:`combine` the
        forecasts made at the ``ready`` ones.

        The points are scored in rounds (the first point of every track, then the second,
        ...), each round's forecasts combined after its points are scored, so a track with
        several points in one step is handled as if they came one by one.

        Args:
            rounds: Per round, the indices (into the ``P``) of its points.
            track_ids: ``P`` each point's track.
            cameras: ``P`` each point's camera name.
            indices: ``[P]`` each point's index within its track.
            uv_px: ``[P, 2]`` the points, px.
            ready: ``[B]`` the points the model forecast from (indices into the ``P``).
            model: ``B`` model forecasts, in the order of ``ready``.
            kalman: ``B`` forecasts of the classical experts of the same windows
                (:meth:`ClassicalPool.forecasts`, or the filter's alone), or None if there
                are none.
            context: ``[B]`` the windows' contexts (default: 0).

        Returns:
            ``(points, forecasts)`` pairs: combined forecasts where the filter's is finite,
            the model's as they are where it is not (or there is none).
        """
        usable = (np.zeros(ready.size, dtype=bool) if kalman is None
                  else kalman.finite_rows())  # tracks with a finite filter forecast
        filtered = kalman if kalman is not None else model  # (only read where usable)
        slot = np.full(len(track_ids), -1, dtype=np.int64)
        slot[ready] = np.arange(ready.size)
        out = []
        for members in rounds:
            self._observe_round(members, track_ids, cameras, indices, uv_px)
            s = slot[members]
            has = s >= 0
            both = members[has][usable[s[has]]]
            if both.size:
                rows = slot[both]
                whole = rows.size == ready.size and bool((rows == np.arange(rows.size)).all())
                out.append((both, self.combine(
                    [track_ids[i] for i in both.tolist()], [cameras[i] for i in both.tolist()],
                    indices[both], model if whole else model.select(rows),
                    filtered if whole else filtered.select(rows),
                    None if context is None else context[rows])))
            raw = members[has][~usable[s[has]]]
            if raw.size:
                out.append((raw, model.select(slot[raw])))
        return out

    def observe_rounds(self, rounds: Sequence[np.ndarray], track_ids: Sequence[int],
                       cameras: Sequence[str], indices: np.ndarray, uv_px: np.ndarray) -> None:
        """:meth:`observe` a tracker step's points (arguments as :meth:`score_rounds`)."""
        for members in rounds:
            self._observe_round(members, track_ids, cameras, indices, uv_px)

    def _observe_round(self, members: np.ndarray, track_ids: Sequence[int],
                       cameras: Sequence[str], indices: np.ndarray, uv_px: np.ndarray) -> None:
        picked = members.tolist()
        self.observe([track_ids[i] for i in picked], [cameras[i] for i in picked],
                     indices[members], uv_px[members])
