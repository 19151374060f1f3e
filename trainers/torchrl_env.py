"""The maze as a TorchRL env, for TorchRL's own collectors: ``PettingZooWrapper``, one group per seat.

coplay's protocols play through ``coplay.play`` (whole trials with a frozen
policy, the same loop as a lab session), but a TorchRL user can collect with
this env instead: ``torchrl_env()`` wraps ``MazeEnv`` with one group per seat
(``("tilt_x", "observation")`` is [1, 8], the action [1, 1]),
``PartnerModule`` puts any ``partners.Partner`` in a seat as a TensorDict
module, and ``SACTrainer.add_rollout(td)`` stores that group's transitions. A trainer is
a partner, so ``PartnerModule(trainer, seat)`` is its policy. The wrapper
resets the env once when it is built (a turn of the start corners): seed a
trial with ``td = env.reset(seed=S)`` and ``env.rollout(..., auto_reset=False,
tensordict=td)``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import TransformedEnv
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.transforms import InitTracker
from torchrl.envs.utils import MarlGroupMapType

from coplay.env import MazeEnv, check_seat
from coplay.play import partner_seed


def torchrl_env(env: MazeEnv | None = None, **env_kwargs: Any) -> TransformedEnv:
    """``env`` (or ``MazeEnv(**env_kwargs)``) as a TorchRL env with a group per seat and an ``is_init`` flag.

    Args:
        env: the maze to wrap; None builds ``MazeEnv(**env_kwargs)``.
        **env_kwargs: ``MazeEnv``'s arguments, when ``env`` is None.

    Returns:
        TorchRL's ``PettingZooWrapper`` (one group per seat, continuous actions, done when any seat is done)
            under an ``InitTracker``; it has reset the env once.
    """
    wrapped = PettingZooWrapper(
        env if env is not None else MazeEnv(**env_kwargs),
        group_map=MarlGroupMapType.ONE_GROUP_PER_AGENT,
        categorical_actions=False,
        use_mask=False,
        done_on_any=True,
    )
    # is_init marks each trial's first frame: PartnerModule resets its partner there.
    return TransformedEnv(wrapped, InitTracker())


class PartnerModule(TensorDictModuleBase):
    """Any partner in ``seat`` as a TensorDict module: reads ``(seat, "observation")``, writes ``(seat, "action")``.

    The partner is reset at every trial's first frame (``is_init``), with the
    seed ``coplay.play`` would give that trial when ``seed`` is set.

    Args:
        partner: any ``partners.Partner`` (a ``SACTrainer`` too).
        seat: the seat it fills, ``"tilt_x"`` or ``"tilt_y"``.
        seed: the session's seed, from which each trial's partner seed is drawn as ``coplay.play`` draws it;
            None resets the partner without a seed.

    Raises:
        ConfigError: an unknown seat.
    """

    def __init__(self, partner: Any, seat: str, *, seed: int | None = None) -> None:
        super().__init__()
        self.partner, self.seat, self.seed = partner, check_seat(seat), seed
        self.in_keys = [(seat, "observation"), "is_init"]
        self.out_keys = [(seat, "action")]
        self.trials = 0

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if bool(tensordict.get("is_init").any()):
            self.partner.reset(self.seat, seed=partner_seed(self.seed, self.trials, self.seat))
            self.trials += 1
        observation = tensordict.get((self.seat, "observation")).reshape(-1).numpy()
        action = np.asarray(self.partner.act(observation), dtype=np.float32).reshape(1, 1)
        tensordict.set((self.seat, "action"), torch.from_numpy(action))
        return tensordict
