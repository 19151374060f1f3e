"""The paper's networks as TorchRL modules, and the fixed observation scales they see.

Actor: a tanh-squashed Gaussian whose mean, tanh(loc), is the test-time
action (``partners.actor``, where the learned partner rebuilds it from an
agent file). Critics: Q(s, a) and, for SAC v1, V(s) (``ValueOperator``).
Every network is ``layers`` x ``hidden`` tanh units, 2 x 32 by default;
``config.critic_norm`` adds layer normalisation to the critics' hidden layers.
"""

from __future__ import annotations

import numpy as np
from torch import nn
from torchrl.modules import MLP, ValueOperator

from coplay.core.config import MazeConfig
from coplay.play.partner import OBSERVATION_SIZE
from partners.actor import ACTION_SIZE, GaussianHead, action_spec, make_actor
from partners.actor import mlp as _mlp
from trainers.config import SACConfig

__all__ = [
    "ACTION_SIZE",
    "OBSERVATION_SIZE",
    "GaussianHead",
    "action_spec",
    "make_actor",
    "make_qvalue",
    "make_value",
    "observation_scales",
]

# The env's speed bound (3 m/s) is a safety bound; reachable ball speeds stay
# under about 1 m/s, so 1 m/s is the scale that puts speeds in about [-1, 1].
SPEED_SCALE = 1.0


def observation_scales(config: MazeConfig) -> np.ndarray:
    """Per-state divisors that bring an observation to about [-1, 1] (saved with every agent)."""
    half, ang, rate = config.half_size, config.limits.max_angle, config.limits.max_rate
    return np.array([half, half, SPEED_SCALE, SPEED_SCALE, ang, ang, rate, rate], dtype=np.float32)


def _critic(inputs: int, config: SACConfig) -> MLP:
    if not config.critic_norm:
        return _mlp(inputs, 1, config)
    # TorchRL's MLP puts the norm after each hidden Linear, before the activation.
    return MLP(
        in_features=inputs, out_features=1, num_cells=[config.hidden] * config.layers, activation_class=nn.Tanh,
        norm_class=nn.LayerNorm, norm_kwargs={"normalized_shape": config.hidden},
    )  # fmt: skip


def make_qvalue(config: SACConfig) -> ValueOperator:
    return ValueOperator(_critic(OBSERVATION_SIZE + ACTION_SIZE, config), in_keys=["observation", "action"])


def make_value(config: SACConfig) -> ValueOperator:
    return ValueOperator(_critic(OBSERVATION_SIZE, config), in_keys=["observation"])
