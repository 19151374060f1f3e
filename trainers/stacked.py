"""SAC's networks as functions of weights stacked along a first, member dimension: one call for K learners.

``trainers.population`` updates a population with them and ``trainers.diagnostics`` probes a learner with them;
each equals, member by member, the TorchRL module ``trainers.learner.SACLearner`` builds (``tests/test_population.py``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch.nn import functional as F

from trainers.learner import squash

_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))
_LOG_2 = math.log(2.0)


def stacked_mlp(x: torch.Tensor, tensors: Sequence[torch.Tensor]) -> torch.Tensor:
    """Tanh MLP on stacked weights: x [G, rows, in], (weight [G, out, in], bias [G, out]) per layer.

    A hidden layer of a critic with ``SACConfig.critic_norm`` has its LayerNorm's scale and shift [G, out] after
    its bias (TorchRL's MLP order): two 2-D tensors more before the next 3-D weight.
    """
    layers: list[list[torch.Tensor]] = []
    for tensor in tensors:
        if tensor.dim() == 3:
            layers.append([tensor])
        else:
            layers[-1].append(tensor)
    for i, layer in enumerate(layers):
        weight, bias, *norm = layer
        x = torch.baddbmm(bias.unsqueeze(-2), x, weight.transpose(-1, -2))
        if norm:
            scale, shift = norm
            x = torch.addcmul(shift.unsqueeze(-2), F.layer_norm(x, x.shape[-1:]), scale.unsqueeze(-2))
        if i < len(layers) - 1:
            x = torch.tanh(x)
    return x


def stacked_gaussian(
    obs: torch.Tensor, actor: Sequence[torch.Tensor], log_std: tuple[float, float]
) -> tuple[torch.Tensor, torch.Tensor]:
    """``partners.actor.GaussianHead`` on stacked weights: loc and scale [K, rows, 1]."""
    loc, raw = stacked_mlp(obs, actor).chunk(2, dim=-1)
    return loc, raw.clamp(*log_std).exp()


def tanh_normal_sample(
    loc: torch.Tensor, scale: torch.Tensor, noise: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """TanhNormal's ``rsample_and_log_prob`` with the given standard-normal noise: action, log-prob [K, rows]."""
    preimage = loc + noise * scale
    action = squash(preimage)
    base = -((preimage - loc) ** 2) / (2 * scale**2) - scale.log() - _LOG_SQRT_2PI
    jacobian = 2.0 * (_LOG_2 - preimage - F.softplus(-2.0 * preimage))
    return action, base.sum(-1) - jacobian.sum(-1)


def twin_q(obs: torch.Tensor, action: torch.Tensor, q: Sequence[torch.Tensor]) -> torch.Tensor:
    """Both Q networks on the same rows: [K, 2, rows]."""
    k, rows = obs.shape[0], obs.shape[1]
    x = torch.cat([obs, action], dim=-1).unsqueeze(1).expand(k, 2, rows, -1).reshape(2 * k, rows, -1)
    flat = [t.reshape(2 * k, *t.shape[2:]) for t in q]
    return stacked_mlp(x, flat).reshape(k, 2, rows)


def split_q(obs: torch.Tensor, action: torch.Tensor, q: Sequence[torch.Tensor]) -> torch.Tensor:
    """SACLoss v1's Q loss input: Q network i on the i-th half of the rows: [K, 2, rows / 2]."""
    k, rows = obs.shape[0], obs.shape[1]
    x = torch.cat([obs, action], dim=-1).reshape(2 * k, rows // 2, -1)
    flat = [t.reshape(2 * k, *t.shape[2:]) for t in q]
    return stacked_mlp(x, flat).reshape(k, 2, rows // 2)
