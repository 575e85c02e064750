"""Distillation: a student network trained on what trained teacher networks forecast.

With ``distill.teachers`` set, every training batch is also fed to the teachers (trained
members, frozen); each draws ``distill.samples`` futures from its mixture per window, and the
student's loss is ``weight`` times its mean NLL per point of those draws plus ``1 - weight``
times its NLL of the true future. The teachers' draws together are a stratified sample of their
equal-weight mixture, which is how an ensemble's members are combined, so one student learns
the ensemble's forecast, spread included, at the cost of one network. The draws' noise comes
from the run's numpy Generator, so a run (and a resumed one) is reproducible.

A teacher must read the same inputs and forecast the same steps as the student
(:data:`MATCHING_FIELDS` of their model configs equal).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from uav_common.configuration import ranged, require, require_ranges
from uav_predict.checkpoint import load_model
from uav_predict.errors import UavPredictError
from uav_predict.model import MdnLstm, ModelConfig, mixture_distribution
from uav_predict.predictors.rnn_mdn import model_file

MATCHING_FIELDS = ('observed', 'horizon', 'scale_floor_px', 'presence_input', 'position_input')
"""What a teacher's model config shares with the student's: the encoded input, its scale
and the forecast steps."""


@dataclass(frozen=True)
class DistillConfig:
    """The ``distill`` section of a training run (off by default).

    Attributes:
        teachers: Trained members (folders holding ``model.pt``, or the files), relative to
            the working directory; empty: no distillation.
        samples: Futures each teacher draws per window and batch.
        weight: Share of the loss on the teachers' draws (the rest: the true future).
    """

    teachers: tuple[str, ...] = ()
    samples: int = ranged(4, 1, 64)
    weight: float = ranged(1.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        require_ranges(self)
        require(all(isinstance(t, str) and t.strip() for t in self.teachers), 'teachers',
                self.teachers, 'a list of member folders or model.pt files')


def load_teachers(config: DistillConfig, student: ModelConfig) -> list[MdnLstm]:
    """The teachers of ``config``, frozen and checked against the student's config.

    Raises:
        CheckpointError: If a teacher's checkpoint is missing or bad, or its run unfinished.
        UavPredictError: If a teacher reads other inputs or forecasts other steps.
    """
    teachers = []
    for name in config.teachers:
        model = load_model(model_file(name))
        differing = [f for f in MATCHING_FIELDS
                     if getattr(model.config, f) != getattr(student, f)]
        if differing:
            msg = (f'distill teacher {name} differs from the student in '
                   + ', '.join(f'model.{f} ({getattr(model.config, f)} != '
                               f'{getattr(student, f)})' for f in differing))
            raise UavPredictError(msg)
        model.requires_grad_(False)
        teachers.append(model)
    return teachers


def teacher_draws(teachers: Sequence[MdnLstm], features: torch.Tensor, samples: int,
                  rng: np.random.Generator) -> torch.Tensor:
    """``[len(teachers) * samples, B, N, 2]`` futures drawn from the teachers' mixtures
    (scaled frame), ``samples`` from each."""
    draws = []
    with torch.no_grad():
        for teacher in teachers:
            loc, scale_tril, logits = teacher.mixture_parameters(features)  # [B, N, K, ...]
            B, N, K = logits.shape
            cumulative = torch.softmax(logits, dim=-1).cumsum(dim=-1)  # [B, N, K]
            uniform = torch.from_numpy(rng.random((samples, B, N, 1), dtype=np.float32))
            component = (uniform > cumulative).sum(dim=-1).clamp_(max=K - 1)  # [S, B, N]
            index = component[..., None, None].expand(samples, B, N, 1, 2)
            chosen_loc = loc.expand(samples, -1, -1, -1, -1).gather(3, index)[..., 0, :]
            tril_index = index[..., None].expand(samples, B, N, 1, 2, 2)
            chosen_tril = scale_tril.expand(samples, -1, -1, -1, -1, -1).gather(
                3, tril_index)[..., 0, :, :]
            noise = torch.from_numpy(rng.standard_normal((samples, B, N, 2, 1),
                                                         dtype=np.float32))
            draws.append(chosen_loc + (chosen_tril @ noise)[..., 0])
    return torch.cat(draws)


def distilled_loss(student: MdnLstm, teachers: Sequence[MdnLstm], features: torch.Tensor,
                   targets: torch.Tensor, config: DistillConfig,
                   rng: np.random.Generator) -> torch.Tensor:
    """The student's loss on one batch (a scalar): mean NLL per point of the teachers'
    draws, weighed with its NLL of ``targets [B, N, 2]`` by ``config.weight``."""
    loc, scale_tril, logits = student.mixture_parameters(features)
    distribution = mixture_distribution(loc, scale_tril, logits)
    terms = []
    if config.weight > 0.0:
        draws = teacher_draws(teachers, features, config.samples, rng)
        terms.append(-config.weight * distribution.log_prob(draws).mean())
    if config.weight < 1.0:
        terms.append(-(1.0 - config.weight) * distribution.log_prob(targets).mean())
    return sum(terms[1:], terms[0])
