"""The agent's policy network as a TorchRL module: what an agent file's actor weights fit.

A tanh-squashed Gaussian (``ProbabilisticActor`` with ``TanhNormal``) whose
mean, tanh(loc), is the test-time action, on an MLP of ``layers`` x ``hidden``
tanh units. It lives with the partners because the learned partner rebuilds
it from an agent file; the trainers build the same network to learn it.
"""

from __future__ import annotations

from typing import Protocol

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal

from coplay.play.partner import OBSERVATION_SIZE

ACTION_SIZE = 1


class NetworkShape(Protocol):
    """What the networks' shape is read from (``trainers.SACConfig`` is one)."""

    @property
    def hidden(self) -> int: ...
    @property
    def layers(self) -> int: ...
    @property
    def log_std_min(self) -> float: ...
    @property
    def log_std_max(self) -> float: ...


def mlp(inputs: int, outputs: int, shape: NetworkShape) -> MLP:
    """``shape.layers`` x ``shape.hidden`` tanh units from ``inputs`` to ``outputs``.

    Args:
        inputs: the input's size.
        outputs: the output's size (the last layer is linear).
        shape: the hidden layers' count and width (``hidden``, ``layers``).

    Returns:
        TorchRL's ``MLP``.
    """
    return MLP(
        in_features=inputs, out_features=outputs, num_cells=[shape.hidden] * shape.layers, activation_class=nn.Tanh
    )


class GaussianHead(nn.Module):
    """An MLP giving a Gaussian's loc and scale, the log-std clamped to the paper's [-20, 2].

    Args:
        shape: the MLP's hidden layers (``hidden``, ``layers``) and the clamp on the log-std (``log_std_min``,
            ``log_std_max``; the paper's are -20 and 2).
    """

    def __init__(self, shape: NetworkShape) -> None:
        super().__init__()
        self.body = mlp(OBSERVATION_SIZE, 2 * ACTION_SIZE, shape)
        self.log_std_min, self.log_std_max = shape.log_std_min, shape.log_std_max

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(loc, scale)``, each [..., 1], for scaled observations [..., 8]; scale is exp(the clamped log-std)."""
        loc, log_std = self.body(observation).chunk(2, dim=-1)
        return loc, log_std.clamp(self.log_std_min, self.log_std_max).exp()


def action_spec() -> Bounded:
    return Bounded(-1.0, 1.0, shape=(ACTION_SIZE,))


def make_actor(shape: NetworkShape) -> ProbabilisticActor:
    """The policy: observation (scaled) -> loc, scale -> a TanhNormal action in [-1, 1].

    Args:
        shape: the network's shape (an ``ActorShape``, or ``trainers.SACConfig``).

    Returns:
        A TorchRL ``ProbabilisticActor`` reading ``"observation"`` (8 scaled floats) and writing ``"loc"``,
            ``"scale"`` and ``"action"``; its mean action is tanh(loc).
    """
    head = TensorDictModule(GaussianHead(shape), in_keys=["observation"], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        head,
        in_keys=["loc", "scale"],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0},
        spec=action_spec(),
    )
