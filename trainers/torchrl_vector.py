"""N batched mazes as one TorchRL env of batch size [N], for the pair: ``vector_torchrl_env(64)``.

The keys follow ``trainers.torchrl_env`` (one group per seat, each with an
agent dimension of 1): ``("tilt_x", "observation")`` is [N, 1, 8], the action
[N, 1, 1], the reward [N, 1, 1]; ``done``, ``terminated`` and ``truncated``
are [N, 1] at the root. A finished world waits for TorchRL's partial reset
(``"_reset"``, as its collectors send it), so TorchRL sees every last frame.
``env.set_seed(S)`` makes the next reset start world i as ``MazeEnv.reset(seed=S + i)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from coplay.core.config import MazeConfig
from coplay.env import SEATS
from coplay.vector.maze import VectorMazeEnv


class VectorTorchRLEnv(EnvBase):
    """``VectorMazeEnv`` (autoreset off) behind TorchRL's ``EnvBase``, batch size [N].

    Args:
        num_envs: how many worlds, N.
        config: one ``MazeConfig`` for every world, or one per world.
        preset: a named maze instead of ``config``.
        threads: worker threads stepping the worlds (None: one per core, at most N).

    Raises:
        ValueError: ``num_envs`` not a positive int, both a config and a preset, or a config list of another length.
    """

    def __init__(
        self,
        num_envs: int,
        config: MazeConfig | Sequence[MazeConfig] | None = None,
        *,
        preset: str | None = None,
        threads: int | None = None,
    ) -> None:
        super().__init__(batch_size=torch.Size([num_envs]), device="cpu")
        self.maze = VectorMazeEnv(num_envs, config, preset=preset, threads=threads, autoreset=False)
        n = num_envs
        space = self.maze.single_observation_space
        low, high = torch.as_tensor(space.low), torch.as_tensor(space.high)
        self.observation_spec = Composite(
            {
                seat: Composite(
                    {"observation": Bounded(low.expand(n, 1, 8), high.expand(n, 1, 8), (n, 1, 8), dtype=torch.float32)},
                    shape=(n, 1),
                )
                for seat in SEATS
            },
            shape=(n,),
        )
        self.action_spec = Composite(
            {
                seat: Composite({"action": Bounded(-1.0, 1.0, (n, 1, 1), dtype=torch.float32)}, shape=(n, 1))
                for seat in SEATS
            },
            shape=(n,),
        )
        self.reward_spec = Composite(
            {seat: Composite({"reward": Unbounded((n, 1, 1), dtype=torch.float32)}, shape=(n, 1)) for seat in SEATS},
            shape=(n,),
        )
        self.done_spec = Composite(
            {key: Categorical(2, (n, 1), dtype=torch.bool) for key in ("done", "terminated", "truncated")}, shape=(n,)
        )
        self._seed: int | None = None
        self._started = False

    def _set_seed(self, seed: int | None) -> None:
        self._seed = seed

    def _observations(self, obs: dict[str, np.ndarray]) -> dict[str, Any]:
        n = self.maze.num_envs
        return {
            seat: TensorDict({"observation": torch.from_numpy(obs[seat]).unsqueeze(1)}, batch_size=(n, 1))
            for seat in SEATS
        }

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        n = self.maze.num_envs
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(n).numpy()
        if not self._started or mask is None or mask.all():
            seed, self._seed = self._seed, None
            obs, _ = self.maze.reset(seed=seed)
            self._started = True
        else:
            seeds = None
            if self._seed is not None:
                seeds = [self._seed + int(i) for i in np.flatnonzero(mask)]
                self._seed = None
            obs = self.maze.reset_worlds(mask, seeds)
        done = torch.zeros(n, 1, dtype=torch.bool)
        return TensorDict(
            {**self._observations(obs), "done": done, "terminated": done.clone(), "truncated": done.clone()},
            batch_size=self.batch_size,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        n = self.maze.num_envs
        actions = {seat: tensordict.get((seat, "action")).reshape(n, 1).numpy() for seat in SEATS}
        obs, rewards, terminations, truncations, _ = self.maze.step(actions)
        terminated = torch.from_numpy(terminations["tilt_x"]).reshape(n, 1)
        truncated = torch.from_numpy(truncations["tilt_x"]).reshape(n, 1)
        out = self._observations(obs)
        for seat in SEATS:
            out[seat].set("reward", torch.from_numpy(rewards[seat].astype(np.float32)).reshape(n, 1, 1))
        return TensorDict(
            {**out, "done": terminated | truncated, "terminated": terminated, "truncated": truncated},
            batch_size=self.batch_size,
        )

    def close(self, *, raise_if_closed: bool = True) -> None:
        """Close the worlds, then the TorchRL env (``raise_if_closed``: as ``EnvBase.close`` takes it)."""
        self.maze.close()
        super().close(raise_if_closed=raise_if_closed)


def vector_torchrl_env(num_envs: int, config: MazeConfig | None = None, **kwargs: Any) -> VectorTorchRLEnv:
    """N batched mazes as a TorchRL env for the pair (see ``VectorTorchRLEnv``).

    Args:
        num_envs: how many worlds, N.
        config: one ``MazeConfig`` for every world (None: the preset's, else ``MazeConfig()``).
        **kwargs: ``VectorTorchRLEnv``'s ``preset`` and ``threads``.

    Returns:
        The ``VectorTorchRLEnv``: each seat's ``observation`` [N, 1, 8], ``action`` [N, 1, 1] and ``reward``
            [N, 1, 1], and ``done``, ``terminated`` and ``truncated`` [N, 1] at the root.

    Raises:
        ValueError: what ``VectorMazeEnv`` refuses.
    """
    return VectorTorchRLEnv(num_envs, config, **kwargs)
