"""SingleSeatEnv: one seat of the maze as a Gymnasium env, the other seat filled by a partner.

For single-agent libraries (Stable-Baselines3 and the like): the agent under
training sees its seat's observation and reward; the partner acts in the other
seat every frame, is reset with each trial, and observes its transitions if it
learns.
"""

from __future__ import annotations

from typing import Any, cast

import gymnasium as gym
import numpy as np

from coplay.env import MazeEnv, check_seat, other_seat
from coplay.play import transition
from coplay.play.partner import check_acts, step_info


class SingleSeatEnv(gym.Env):
    """One seat of the maze for the agent under training; ``partner`` plays the other seat every frame.

    ``gymnasium.make("coplay/maze-paper-v1", partner=SPEC)`` makes one from strings (``partners.gymnasium_envs``).

    Args:
        partner: the other seat's player: any ``Partner`` (``reset`` and ``act``; ``observe`` if it learns).
        seat: the agent's seat: ``"tilt_x"`` (theta, the robot's in the paper) or ``"tilt_y"``.
        **env_kwargs: ``MazeEnv``'s (``config``, ``preset``, ``render_mode``, ``render_size``, ``backend``).

    Raises:
        ConfigError: an unknown seat.
        TypeError: a partner without ``reset`` or ``act``.

    Examples:
        >>> import numpy as np, coplay
        >>> from partners import ScriptedHuman
        >>> env = coplay.SingleSeatEnv(ScriptedHuman("expert"), seat="tilt_x")
        >>> observation, info = env.reset(seed=0)
        >>> observation.shape, env.action_space
        ((8,), Box(-1.0, 1.0, (1,), float32))
        >>> observation, reward, terminated, truncated, info = env.step(np.zeros(1, np.float32))
        >>> reward, terminated, truncated
        (-1.0, False, False)
    """

    def __init__(self, partner: Any, seat: str = "tilt_x", **env_kwargs: Any) -> None:
        self.seat = check_seat(seat)
        self.partner_seat = other_seat(seat)
        self.partner = check_acts(partner, "Partner")
        self.maze = MazeEnv(**env_kwargs)
        self.observation_space = self.maze.observation_space(seat)
        self.action_space = self.maze.action_space(seat)
        self.render_mode = self.maze.render_mode
        self.metadata = {
            "render_modes": self.maze.metadata["render_modes"],
            "render_fps": self.maze.metadata["render_fps"],
        }
        self._observe = getattr(partner, "observe", None)
        self._obs: dict[str, np.ndarray] = {}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        obs, infos = self.maze.reset(seed=seed, options=options)
        # The partner's randomness follows this env's seed, so a seeded reset repeats the trial.
        self.partner.reset(self.partner_seat, seed=int(self.np_random.integers(2**63)))
        self._obs = obs
        return obs[self.seat], cast(dict[str, Any], infos[self.seat])

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self._obs:
            raise RuntimeError("call reset() before step()")
        p = self.partner_seat
        actions = {self.seat: action, p: self.partner.act(self._obs[p])}
        partner_info = step_info(self.partner)
        obs, rewards, terminations, truncations, infos = self.maze.step(actions)
        if callable(self._observe):
            self._observe(
                transition(p, self._obs, actions, rewards, obs, terminations, truncations, infos, partner_info)
            )
        self._obs = obs
        s = self.seat
        return obs[s], rewards[s], terminations[s], truncations[s], cast(dict[str, Any], infos[s])

    def render(self) -> np.ndarray | None:
        return self.maze.render()

    def close(self) -> None:
        self.maze.close()
