"""An ensemble of :class:`~uav_predict.model.MdnLstm` of one config evaluated as one network:
:class:`StackedMdnLstm` (members side by side along a leading axis, what
:class:`uav_predict.predictors.rnn_mdn.EnsemblePredictor` runs by default) and
:class:`FusedMdnLstm` (one block-diagonal network of ``M`` times the width).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import cast

import numpy as np
import torch
from torch import nn
from torch.nn import functional

from uav_predict.model import (
    MdnLstm,
    ModelConfig,
    mixture_from_raw,
    model_inputs,
    network_predict_px,
)


def _linear(layers: nn.Sequential, index: int) -> nn.Linear:
    """Layer ``index`` of an embedding or head (indexing ``nn.Sequential`` is typed
    ``nn.Module``)."""
    return cast(nn.Linear, layers[index])


def _same_members(members: Sequence[MdnLstm], verb: str, *, any_presence: bool = False
                  ) -> MdnLstm:
    """The first of ``members``, after checking that all share its config and extrapolation
    map (what lets them be ``verb`` into one network); with ``any_presence``, their configs
    may differ in ``presence_input``.

    Raises:
        ValueError: If there are none, or they differ.
    """
    if not members:
        msg = f'nothing to be {verb}'
        raise ValueError(msg)
    first = members[0]

    def shape(config: ModelConfig) -> ModelConfig:
        return dataclasses.replace(config, presence_input=False) if any_presence else config

    if any(shape(m.config) != shape(first.config)
           or not torch.equal(m.extrapolation, first.extrapolation) for m in members):
        msg = f'only networks with the same config and extrapolation map can be {verb}'
        raise ValueError(msg)
    return first


class FusedMdnLstm(nn.Module):
    """Several :class:`MdnLstm` of one config run as one network: the equal-weight mixture
    of their mixtures, in one pass.

    An ensemble's members are independent networks of the same shape. Side by side they are
    one network of ``M`` times the width whose weights are block-diagonal: the embeddings
    stacked, one LSTM whose every gate matrix holds the members' matrices on its diagonal
    (torch orders the gates input, forget, cell, output; each gate's rows are the members'
    rows in turn), and block-diagonal head layers. The zero blocks contribute exact zeros, so
    each member's numbers are its own up to float summation order (tested against the
    members one by one). For the small batches of online tracking one pass of the wide
    network costs about as much as one member (``benchmarks/bench_train.py``), but it does
    ``M`` times the arithmetic; :class:`StackedMdnLstm` does neither and is what
    :class:`uav_predict.predictors.rnn_mdn.EnsemblePredictor` runs by default.

    The output has ``M x K`` components, member by member, each member's weights divided by
    ``M`` (logits: the member's log-softmax minus ``log M``), as
    :class:`uav_predict.predictors.rnn_mdn.EnsemblePredictor` concatenates them.

    Args:
        members: Networks with identical :class:`ModelConfig` and extrapolation map.

    Raises:
        ValueError: If the members differ in config or extrapolation map, or there are none.
    """

    extrapolation: torch.Tensor  # buffer [N, T], the members' map

    def __init__(self, members: Sequence[MdnLstm]) -> None:
        super().__init__()
        first = _same_members(members, 'fused')
        c = first.config
        M, E, H = len(members), c.embedding_size, c.hidden_size
        self.members = M
        self.member_components = c.components
        self.config = dataclasses.replace(c, components=M * c.components)
        self.register_buffer('extrapolation', first.extrapolation.clone())
        self.embedding = nn.Sequential(nn.Linear(c.input_features, M * E), nn.ReLU())
        self.lstm = nn.LSTM(M * E, M * H, batch_first=True)
        outputs = c.horizon * c.components * MdnLstm.PARAMETERS_PER_COMPONENT
        self.head = nn.Sequential(nn.Linear(M * H, M * c.head_size), nn.ReLU(),
                                  nn.Linear(M * c.head_size, M * outputs))
        with torch.no_grad():
            embedding = _linear(self.embedding, 0)
            embedding.weight.copy_(torch.cat([_linear(m.embedding, 0).weight for m in members]))
            embedding.bias.copy_(torch.cat([_linear(m.embedding, 0).bias for m in members]))
            for name in ('weight_ih_l0', 'weight_hh_l0', 'bias_ih_l0', 'bias_hh_l0'):
                parts = [getattr(m.lstm, name).view(4, H, -1) for m in members]  # [gate, H, in]
                fused = getattr(self.lstm, name).view(4, M * H, -1)
                fused.zero_()
                for j, part in enumerate(parts):
                    if name.startswith('weight'):
                        width = part.shape[-1]
                        fused[:, j * H:(j + 1) * H, j * width:(j + 1) * width] = part
                    else:
                        fused[:, j * H:(j + 1) * H] = part
            for index in (0, 2):
                layer = _linear(self.head, index)
                layer.weight.copy_(torch.block_diag(*[_linear(m.head, index).weight
                                                      for m in members]))
                layer.bias.copy_(torch.cat([_linear(m.head, index).bias for m in members]))

    def mixture_parameters(self, features: torch.Tensor
                           ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """As :meth:`MdnLstm.mixture_parameters`, with ``M x K`` components."""
        B, N = features.shape[0], self.config.horizon
        M, K = self.members, self.member_components
        _, (h, _) = self.lstm(self.embedding(features))  # h: [1, B, M H]
        raw = self.head(h[-1]).view(B, M, N, K, MdnLstm.PARAMETERS_PER_COMPONENT)
        logits = functional.log_softmax(raw[..., 5], dim=-1) - math.log(M)  # [B, M, N, K]
        raw = raw.transpose(1, 2).reshape(B, N, M * K, MdnLstm.PARAMETERS_PER_COMPONENT)
        loc, scale_tril, _ = mixture_from_raw(raw, features, self.extrapolation, self.config)
        return loc, scale_tril, logits.transpose(1, 2).reshape(B, N, M * K)

    def predict_px(self, observed_px: torch.Tensor, position: torch.Tensor | None = None,
                   presence: torch.Tensor | None = None
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """As :meth:`MdnLstm.predict_px`, with ``M x K`` components."""
        return network_predict_px(self, observed_px, position, presence)


class StackedMdnLstm:
    """Several :class:`MdnLstm` of one config evaluated side by side, for inference only:
    the members' weights stacked along a leading member axis and every layer one batched
    matrix product over it (``torch.baddbmm``), so ``M`` members cost one member's number of
    calls and exactly their own arithmetic (no zero blocks, unlike :class:`FusedMdnLstm`).

    The LSTM is written out by hand: the embedding and the input projection of all ``T``
    steps are two batched products (``[M, T B, E] @ [M, E, 4H]``), and each step then adds
    only ``h @ W_hh`` (none at the first step, whose state is zero) before the gate
    nonlinearities, applied in place. The weights are rearranged once, here: the gates
    reordered to input, forget, output, cell, and the cell gate's rows doubled (exact in
    floating point), so that one sigmoid covers all four gates with
    ``tanh(x) = 2 sigmoid(2x) - 1`` (torch's ``tanh`` costs about three sigmoids on CPU);
    the head's outputs reordered parameter-major (``[6, K, N]``), so that each mixture
    parameter is one contiguous block. The mixture is decoded batched over members too,
    straight to pixels, with the covariance ``scale^2 L L^T`` written out for
    ``L = [[d_u, 0], [c d_v, d_v]]``.

    Same numbers as the members one by one (:meth:`MdnLstm.predict_px`) up to float
    rounding (summation order; the tanh identity, about 1e-7 absolute), components member
    by member, each member's weights divided by ``M``, as
    :class:`uav_predict.predictors.rnn_mdn.EnsemblePredictor` concatenates them. The weights
    are copied here: later changes to the members are not seen.

    Members may differ in ``presence_input``: the stack then reads the presence feature
    (:attr:`config` has it), and a member without it has a zero weight for it, which adds
    exact zeros to its embedding's sums.

    Args:
        members: Networks with identical :class:`ModelConfig` (up to ``presence_input``) and
            extrapolation map.

    Raises:
        ValueError: If the members differ in config or extrapolation map, or there are none.
    """

    def __init__(self, members: Sequence[MdnLstm]) -> None:
        first = _same_members(members, 'stacked', any_presence=True)
        reads_presence = any(m.config.presence_input for m in members)
        c = dataclasses.replace(first.config, presence_input=reads_presence)
        self.config = c
        self.members = len(members)
        self.member_components = c.components
        H, N, K = c.hidden_size, c.horizon, c.components
        P = MdnLstm.PARAMETERS_PER_COMPONENT
        # torch's gate order (input, forget, cell, output) -> input, forget, output, cell
        gates = torch.cat([torch.arange(0, 2 * H), torch.arange(3 * H, 4 * H),
                           torch.arange(2 * H, 3 * H)])
        gain = torch.ones(4 * H, 1)
        gain[3 * H:] = 2.0
        # head outputs (step, component, parameter) -> (parameter, component, step)
        outputs = torch.arange(N * K * P).view(N, K, P).permute(2, 1, 0).reshape(-1)

        def stack(tensors: Sequence[torch.Tensor]) -> torch.Tensor:
            return torch.stack([t.detach().to(torch.float32) for t in tensors]).contiguous()

        with torch.no_grad():
            self.extrapolation_t = first.extrapolation.detach().T.contiguous()  # [T, N]
            embeddings = [_linear(m.embedding, 0) for m in members]
            hiddens = [_linear(m.head, 0) for m in members]
            outs = [_linear(m.head, 2) for m in members]
            # a member that does not read presence: a zero row for that (last) feature
            self.embedding_weight = stack([
                e.weight.T if m.config.presence_input == reads_presence
                else functional.pad(e.weight.T, (0, 0, 0, 1))
                for e, m in zip(embeddings, members, strict=True)])  # [M, F, E]
            self.embedding_bias = stack([e.bias[None] for e in embeddings])  # [M, 1, E]
            self.input_weight = stack([(gain * m.lstm.get_parameter('weight_ih_l0')[gates]).T
                                       for m in members])  # [M, E, 4H]
            self.hidden_weight = stack([(gain * m.lstm.get_parameter('weight_hh_l0')[gates]).T
                                        for m in members])  # [M, H, 4H]
            self.gate_bias = stack([(gain[:, 0] * (m.lstm.get_parameter('bias_ih_l0')
                                                   + m.lstm.get_parameter('bias_hh_l0'))
                                     [gates])[None] for m in members])  # [M, 1, 4H]
            self.head_weight = stack([h.weight.T for h in hiddens])  # [M, H, D]
            self.head_bias = stack([h.bias[None] for h in hiddens])  # [M, 1, D]
            self.out_weight = stack([o.weight[outputs].T for o in outs])  # [M, D, O]
            self.out_bias = stack([o.bias[outputs][None] for o in outs])  # [M, 1, O]

    def predict_px(self, observed_px: torch.Tensor, position: torch.Tensor | None = None,
                   presence: torch.Tensor | None = None
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The ensemble's mixture in pixels; call under ``torch.inference_mode``.

        Args:
            observed_px: ``[B, T, 2]`` float32 pixels (``T = config.observed``), missed
                frames filled.
            position: ``[B, T, 2]`` image-centre offsets, required by ``position_input``
                models (see :func:`~uav_predict.model.encode_inputs`).
            presence: ``[B, T]`` 1 detected, 0 filled, for ``presence_input`` models
                (default: all detected); ignored by the others.

        Returns:
            Member-major views (``M`` first, components of a member together):
            ``loc_px [M, B, 2, K, N]``, ``cov_px2 [M, B, 4, K, N]`` (the covariance's
            elements ``uu, uv, vu, vv``, not the Cholesky factor of
            :meth:`MdnLstm.predict_px`) and ``weight [M, B, K, N]`` (each member's softmax
            divided by ``M``). :func:`ensemble_layout` reorders them to ``[B, N, M K, ...]``.
        """
        c = self.config
        features, origin, scale = model_inputs(c, observed_px, position, presence)
        B, T, F = features.shape
        M, N, K, H = self.members, c.horizon, self.member_components, c.hidden_size
        # Time-major rows, so that step t of every member is the slice [:, t].
        rows = features.transpose(0, 1).reshape(1, T * B, F).expand(M, T * B, F)
        embedded = torch.baddbmm(self.embedding_bias, rows, self.embedding_weight).relu_()
        inputs = torch.baddbmm(self.gate_bias, embedded, self.input_weight).view(M, T, B, 4 * H)
        hidden = self._last_hidden(inputs)
        raw = torch.baddbmm(self.out_bias, torch.baddbmm(self.head_bias, hidden,
                                                         self.head_weight).relu_(),
                            self.out_weight).view(M, B, MdnLstm.PARAMETERS_PER_COMPONENT, K, N)
        scale = scale[:, None, None, None]  # [B, 1, 1, 1]
        loc = raw[:, :, 0:2]  # [M, B, 2, K, N]
        if c.residual:
            baseline = features[..., 0:2].transpose(1, 2) @ self.extrapolation_t  # [B, 2, N]
            loc = loc + baseline[:, :, None, :]
        loc_px = torch.addcmul(origin[:, :, None, None], loc, scale)
        diagonal = (functional.softplus(raw[:, :, 2:4]) + c.min_sigma).mul_(scale)  # px
        d_u, d_v = diagonal[:, :, 0], diagonal[:, :, 1]  # [M, B, K, N]
        below = raw[:, :, 4] * d_v  # L[1, 0] in px
        across = d_u * below
        cov = torch.stack([d_u * d_u, across, across, torch.addcmul(d_v * d_v, below, below)],
                          dim=2)
        weight = raw[:, :, 5].softmax(dim=2).div_(M)
        return loc_px, cov, weight


    def _last_hidden(self, inputs: torch.Tensor) -> torch.Tensor:
        """The LSTM's ``[M, B, H]`` hidden state after the last of the ``T`` steps of the
        input projections ``inputs [M, T, B, 4H]`` (gates reordered, see the class)."""
        M, T, B, H = inputs.shape[0], inputs.shape[1], inputs.shape[2], self.config.hidden_size
        hidden = cell = None
        for t in range(T):
            gates = (inputs[:, t] if hidden is None  # zero state: no h @ W_hh
                     else torch.baddbmm(inputs[:, t], hidden, self.hidden_weight))
            gates.sigmoid_()
            i, f, o, g = gates.view(M, B, 4, H).unbind(2)
            # c = f c + i tanh(x_g) with tanh(x_g) = 2 g - 1 (the cell gate's rows doubled)
            if cell is None:  # zero state: no forget term
                cell = torch.addcmul(-i, i, g, value=2.0)
            else:
                cell.mul_(f).sub_(i).addcmul_(i, g, value=2.0)
            # h = o tanh(c) = 2 o sigmoid(2 c) - o
            hidden = torch.mul(cell, 2.0).sigmoid_().mul_(o).mul_(2.0).sub_(o)
        assert hidden is not None  # T >= 1: encode_inputs has indexed the last step
        return hidden


def ensemble_layout(loc_px: np.ndarray, cov_px2: np.ndarray, weight: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:meth:`StackedMdnLstm.predict_px`'s member-major arrays as C-ordered float64
    ``mean [B, N, M K, 2]``, ``cov [B, N, M K, 2, 2]`` and ``weight [B, N, M K]``."""
    M, B, _, K, N = loc_px.shape
    mean = loc_px.transpose(1, 4, 0, 3, 2).astype(np.float64, order='C')
    cov = cov_px2.transpose(1, 4, 0, 3, 2).astype(np.float64, order='C')
    weight = weight.transpose(1, 3, 0, 2).astype(np.float64, order='C')
    return (mean.reshape(B, N, M * K, 2), cov.reshape(B, N, M * K, 2, 2),
            weight.reshape(B, N, M * K))
