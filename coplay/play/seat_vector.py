"""SeatVectorEnv: one seat of N batched mazes as a Gymnasium ``VectorEnv``, a partner in the other seat of each.

For single-agent libraries that step many envs at once (Stable-Baselines3
through a VecEnv adapter, CleanRL-style PPO on Gymnasium's vector API): world
i plays as ``SingleSeatEnv.reset(seed=S + i)`` would, its partner reset with
the seed that env would give it, bit for bit. The partner is a
``BatchedPartner``: one ``act`` call for all N worlds (``partners.batched``
makes one from any partner spec: a learned agent is one forward for all
worlds). Finished worlds are reset in the same step (``AutoresetMode.SAME_STEP``).
The partner does not learn here: unlike ``SingleSeatEnv``, no ``observe`` is
called (a learning partner plays what it knew at the start).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from coplay.core.config import MazeConfig
from coplay.env import check_seat, other_seat
from coplay.play.partner import Partner, check_acts
from coplay.vector.maze import VectorMazeEnv


@runtime_checkable
class BatchedPartner(Protocol):
    """Fills one seat in each of N worlds: ``act`` maps (N, 8) observations to (N, 1) actions in one call."""

    name: str

    def reset(self, seat: str, worlds: Sequence[int], seeds: Sequence[int | None]) -> None:
        """The given worlds start a trial; each world's partner takes its seed (as ``Partner.reset`` does)."""
        ...

    def act(self, observations: np.ndarray) -> np.ndarray:
        """Every world's action for one control frame.

        Args:
            observations: [N, 8] float32, world w's row its seat's observation (as ``Partner.act`` takes it).

        Returns:
            [N, 1]: world w's row its action, as ``Partner.act`` returns it.
        """
        ...


class PartnerPerWorld:
    """A ``BatchedPartner`` from N independent partners, one per world (any ``Partner``).

    Args:
        partners: world w's partner at index w; each is reset and acts on its own world only.

    Raises:
        ValueError: no partners, or (from ``act``) observations for another number of worlds.
    """

    def __init__(self, partners: Sequence[Partner]) -> None:
        if not partners:
            raise ValueError("PartnerPerWorld needs at least one partner")
        self.partners = list(partners)
        self.name = self.partners[0].name

    def reset(self, seat: str, worlds: Sequence[int], seeds: Sequence[int | None]) -> None:
        for i, seed in zip(worlds, seeds, strict=True):
            self.partners[i].reset(seat, seed=seed)

    def act(self, observations: np.ndarray) -> np.ndarray:
        if len(observations) != len(self.partners):
            raise ValueError(f"{len(self.partners)} partners cannot act in {len(observations)} worlds")
        return np.stack(
            [
                np.asarray(p.act(o), dtype=np.float32).reshape(1)
                for p, o in zip(self.partners, observations, strict=True)
            ]
        )


class SeatVectorEnv(gym.vector.VectorEnv):
    """``seat`` of N mazes for the agent under training; ``partner`` (a ``BatchedPartner``) plays the other.

    A Gymnasium ``VectorEnv`` with same-step autoreset. ``gymnasium.make_vec("coplay/maze-paper-v1", num_envs=N,
    vectorization_mode="vector_entry_point", partner=SPEC)`` makes one from strings.

    Args:
        num_envs: how many worlds.
        partner: the other seat of every world: one ``act`` call for all N observations
            (``partners.batched.batched_partner(spec, N)`` turns any partner spec into one).
        seat: the agent's seat.
        config: one ``MazeConfig`` for every world, or one per world.
        preset: a name of ``coplay.PRESETS`` instead of ``config``.
        threads: worker threads stepping the worlds.

    Raises:
        ConfigError: an unknown seat.
        TypeError: a partner without ``reset`` or ``act``.

    Examples:
        >>> import numpy as np
        >>> from coplay.play.seat_vector import SeatVectorEnv
        >>> from partners.batched import batched_partner
        >>> envs = SeatVectorEnv(3, batched_partner("scripted:expert", 3, seat="tilt_y"), seat="tilt_x")
        >>> observations, infos = envs.reset(seed=0)
        >>> observations.shape
        (3, 8)
        >>> observations, rewards, terminations, truncations, infos = envs.step(np.zeros((3, 1), np.float32))
        >>> rewards.tolist()
        [-1.0, -1.0, -1.0]
        >>> envs.close()
    """

    def __init__(
        self,
        num_envs: int,
        partner: BatchedPartner,
        seat: str = "tilt_x",
        config: MazeConfig | Sequence[MazeConfig] | None = None,
        *,
        preset: str | None = None,
        threads: int | None = None,
    ) -> None:
        self.seat = check_seat(seat)
        self.partner_seat = other_seat(seat)
        self.partner = check_acts(partner, "BatchedPartner")
        self.maze = VectorMazeEnv(num_envs, config, preset=preset, threads=threads)
        self.num_envs = num_envs
        self.single_observation_space = self.maze.single_observation_space
        self.single_action_space = self.maze.single_action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}
        self.render_mode = None
        # Each world's own stream of partner seeds, as a SingleSeatEnv seeded like it draws them.
        self._rngs = [seeding.np_random(None)[0] for _ in range(num_envs)]
        self._partner_obs: np.ndarray | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every world: world i as ``SingleSeatEnv.reset(seed=seed + i, options=options)``."""
        obs, infos = self.maze.reset(seed=seed, options=options)
        if seed is not None:
            self._rngs = [seeding.np_random(int(seed) + i)[0] for i in range(self.num_envs)]
        self._reset_partner(range(self.num_envs))
        self._partner_obs = obs[self.partner_seat]
        return obs[self.seat], infos[self.seat]

    def _reset_partner(self, worlds: Sequence[int]) -> None:
        seeds = [int(self._rngs[i].integers(2**63)) for i in worlds]
        self.partner.reset(self.partner_seat, list(worlds), seeds)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if self._partner_obs is None:
            raise RuntimeError("call reset() before step()")
        partner_actions = np.asarray(self.partner.act(self._partner_obs), dtype=np.float32)
        if partner_actions.shape != (self.num_envs, 1):
            raise ValueError(
                f"partner {self.partner.name!r} gave actions of shape {partner_actions.shape}, not ({self.num_envs}, 1)"
            )
        obs, rewards, terminations, truncations, infos = self.maze.step(
            {self.seat: actions, self.partner_seat: partner_actions}
        )
        s = self.seat
        done = terminations[s] | truncations[s]
        if done.any():
            self._reset_partner(np.flatnonzero(done).tolist())
        self._partner_obs = obs[self.partner_seat]
        return obs[s], rewards[s], terminations[s], truncations[s], infos[s]

    def close_extras(self, **kwargs: Any) -> None:
        self.maze.close()
