"""The paper's networks as TorchRL modules, and the fixed observation scales they see.

Actor: a tanh-squashed Gaussian (``ProbabilisticActor`` with ``TanhNormal``)
whose mean, tanh(loc), is the test-time action. Critics: Q(s, a) and, for SAC
v1, V(s) (``ValueOperator``). Every network is ``layers`` x ``hidden`` tanh
units, 2 x 32 by default.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator

from coplay.config import MazeConfig
from trainers.config import SACConfig

OBSERVATION_SIZE = 8
ACTION_SIZE = 1
# The env's speed bound (3 m/s) is a safety bound; reachable ball speeds stay
# under about 1 m/s, so 1 m/s is the scale that puts speeds in about [-1, 1].
SPEED_SCALE = 1.0


def observation_scales(config: MazeConfig) -> np.ndarray:
    """Per-state divisors that bring an observation to about [-1, 1] (saved with every agent)."""
    half, ang, rate = config.half_size, config.limits.max_angle, config.limits.max_rate
    return np.array([half, half, SPEED_SCALE, SPEED_SCALE, ang, ang, rate, rate], dtype=np.float32)


class GaussianHead(nn.Module):
    """An MLP giving a Gaussian's loc and scale, the log-std clamped to the paper's [-20, 2]."""

    def __init__(self, config: SACConfig) -> None:
        super().__init__()
        self.body = _mlp(OBSERVATION_SIZE, 2 * ACTION_SIZE, config)
        self.log_std_min, self.log_std_max = config.log_std_min, config.log_std_max

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc, log_std = self.body(observation).chunk(2, dim=-1)
        return loc, log_std.clamp(self.log_std_min, self.log_std_max).exp()


def _mlp(inputs: int, outputs: int, config: SACConfig) -> MLP:
    return MLP(
        in_features=inputs, out_features=outputs, num_cells=[config.hidden] * config.layers, activation_class=nn.Tanh
    )


def action_spec() -> Bounded:
    return Bounded(-1.0, 1.0, shape=(ACTION_SIZE,))


def make_actor(config: SACConfig) -> ProbabilisticActor:
    head = TensorDictModule(GaussianHead(config), in_keys=["observation"], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        head,
        in_keys=["loc", "scale"],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0},
        spec=action_spec(),
    )


def make_qvalue(config: SACConfig) -> ValueOperator:
    return ValueOperator(_mlp(OBSERVATION_SIZE + ACTION_SIZE, 1, config), in_keys=["observation", "action"])


def make_value(config: SACConfig) -> ValueOperator:
    return ValueOperator(_mlp(OBSERVATION_SIZE, 1, config), in_keys=["observation"])
