"""VectorMazeEnv: N mazes as one batched PettingZoo-style parallel env (dict of seat -> arrays of N).

``reset(seed=S)`` resets world i as ``MazeEnv.reset(seed=S + i)`` would, and
``step`` takes ``{seat: (N, 1)}`` and returns the parallel API's five dicts with
arrays of N. Infos are batched the way Gymnasium's vector envs batch them: each
key an array of N beside a ``_key`` mask (both seats get the same info object,
its masks one shared array: read them, copy before changing them). A finished world is reset in the same
step (Gymnasium's ``SAME_STEP`` autoreset): its last observation and info are
kept in ``infos[seat]["final_obs"]`` and ``["final_info"]``, masked by
``_final_obs`` and ``_final_info``. With ``autoreset=False`` a finished world
waits for ``reset_worlds``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, cast

import numpy as np
from gymnasium import spaces

from coplay.core.config import MazeConfig
from coplay.core.config import preset as named_preset
from coplay.env import SEATS, check_seat, seat_info
from coplay.env.maze import action_box, trial_reward
from coplay.physics.numbers import ARRAYS
from coplay.vector.worlds import FrameArrays, Worlds, check_actions

Infos = dict[str, Any]


class VectorMazeEnv:
    """N copies of the maze stepped together, with batched PettingZoo-style ``reset``/``step`` (``vector_env``).

    Args:
        num_envs: how many worlds.
        config: one ``MazeConfig`` for every world, or one per world.
        preset: a named maze instead of ``config``.
        threads: worker threads stepping the worlds (None: one per core, at most ``num_envs``).
        autoreset: start a world's next trial in the step that ends one (Gymnasium's same-step autoreset);
            False leaves a finished world until ``reset_worlds``.

    Raises:
        ValueError: ``num_envs`` not a positive int, both a config and a preset, or a config list of another length.
    """

    metadata: dict[str, Any] = {"name": "coplay_maze_vector_v0", "autoreset_mode": "SameStep", "render_modes": []}

    def __init__(
        self,
        num_envs: int,
        config: MazeConfig | Sequence[MazeConfig] | None = None,
        *,
        preset: str | None = None,
        threads: int | None = None,
        autoreset: bool = True,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
        if config is not None and preset is not None:
            raise ValueError("give either config or preset, not both")
        if isinstance(config, MazeConfig) or config is None:
            configs = [config or (named_preset(preset) if preset is not None else MazeConfig())] * num_envs
        else:
            configs = list(config)
            if len(configs) != num_envs or not all(isinstance(c, MazeConfig) for c in configs):
                raise ValueError(f"config must be one MazeConfig or a sequence of {num_envs} (one per world)")
        self.num_envs = num_envs
        self.configs = configs
        self.autoreset = autoreset
        self.metadata = {**self.metadata, "autoreset_mode": "SameStep" if autoreset else "Disabled"}
        self.possible_agents = list(SEATS)
        self.agents: list[str] = []
        self._worlds = Worlds(configs, threads=threads)
        self.threads = self._worlds.threads
        # The widest bounds of the worlds' spaces (they differ only where the worlds' physics do).
        high = self._worlds.high.max(axis=0)
        low = -high
        self.single_observation_space = spaces.Box(low, high, dtype=np.float32)
        self.single_action_space = action_box()
        self._observation_space = spaces.Box(
            np.tile(low, (num_envs, 1)), np.tile(high, (num_envs, 1)), dtype=np.float32
        )
        self._action_space = spaces.Box(-1.0, 1.0, shape=(num_envs, 1), dtype=np.float32)
        self._goal_reward = np.array([c.goal_reward for c in configs], dtype=np.float64)
        self._step_reward = np.array([c.step_reward for c in configs], dtype=np.float64)
        self._done = np.zeros(num_envs, dtype=bool)  # finished worlds waiting for reset_worlds (autoreset off)

    def observation_space(self, agent: str) -> spaces.Box:
        """The batched observation space of ``agent``'s seat: (N, 8) float32, the widest of the worlds' bounds.

        Raises:
            ConfigError: an unknown seat.
        """
        check_seat(agent)
        return self._observation_space

    def action_space(self, agent: str) -> spaces.Box:
        """The batched action space of ``agent``'s seat: (N, 1) float32 in [-1, 1].

        Raises:
            ConfigError: an unknown seat.
        """
        check_seat(agent)
        return self._action_space

    # -- trials --------------------------------------------------------------------------------

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Infos]]:
        """Start a trial in every world: world i as ``MazeEnv.reset(seed=seed + i, options=options)``.

        Args:
            seed: world i's seed is ``seed + i``; None: each world's RNG and turn of start corners go on.
            options: ``MazeEnv.reset``'s options (``start_corner`` or ``state``), the same for every world.

        Returns:
            ``(observations, infos)``: each seat's (N, 8) float32 observations (a copy per seat), and one
                batched info object for both seats (``MazeEnv``'s keys, each an array of N beside its ``_key``
                mask).

        Raises:
            ValueError: a seed that is not an int or None, or options ``MazeEnv.reset`` refuses.
        """
        n = self.num_envs
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
            raise ValueError(f"seed must be an int or None, got {seed!r}")
        seeds = [None] * n if seed is None else [int(seed) + i for i in range(n)]
        self._worlds.reset(range(n), seeds, [options] * n)
        self._done[:] = False
        self.agents = list(SEATS)
        out = self._worlds.out
        clipped = np.zeros(n, dtype=bool)
        info = self._infos(out, clipped, clipped)
        return self._per_seat(out.obs), {seat: info for seat in SEATS}

    def reset_worlds(
        self,
        worlds: Sequence[int] | np.ndarray,
        seeds: Sequence[int | None] | None = None,
        options: dict[str, Any] | Sequence[dict[str, Any] | None] | None = None,
    ) -> dict[str, np.ndarray]:
        """Start a new trial in some worlds only (a bool mask of N, or indices), each as ``MazeEnv.reset(seed,
        options)`` (one options dict for all, or one per world); the observations of all worlds.

        Args:
            worlds: the worlds to reset: a bool mask of N, or indices in [0, N).
            seeds: one seed per world reset (None: their RNGs and turns of start corners go on).
            options: one ``MazeEnv.reset`` options dict for all of them, or a list or tuple of one per world.

        Returns:
            Each seat's (N, 8) float32 observations of every world (a copy per seat).

        Raises:
            ValueError: a mask of another shape, indices out of range or not integers, ``seeds`` or ``options``
                not one per world reset, or options ``MazeEnv.reset`` refuses.
        """
        chosen = self._indices(worlds)
        seeds = [None] * len(chosen) if seeds is None else [None if x is None else int(x) for x in seeds]
        per_world: list[dict[str, Any] | None] = (
            list(options)
            if isinstance(options, (list, tuple))
            else [cast(dict[str, Any] | None, options)] * len(chosen)
        )
        if len(seeds) != len(chosen) or len(per_world) != len(chosen):
            raise ValueError(f"give one seed and one options dict per world reset ({len(chosen)})")
        self._worlds.reset(chosen, seeds, per_world)
        self._done[chosen] = False
        self.agents = list(SEATS)
        return self._per_seat(self._worlds.out.obs)

    def _indices(self, worlds: Sequence[int] | np.ndarray) -> list[int]:
        index = np.asarray(worlds)
        if index.dtype != bool and index.size and index.dtype.kind not in "iu":
            raise ValueError(f"worlds must be a bool mask of {self.num_envs} or world indices, got {index.dtype}")
        if index.dtype == bool:
            if index.shape != (self.num_envs,):
                raise ValueError(f"a mask of worlds has shape ({self.num_envs},), got {index.shape}")
            index = np.flatnonzero(index)
        chosen = [int(i) for i in index.reshape(-1)]
        if any(not 0 <= i < self.num_envs for i in chosen):
            raise ValueError(f"worlds must be in [0, {self.num_envs}), got {chosen}")
        return chosen

    def step(
        self, actions: dict[str, Any], *, worlds: Sequence[int] | np.ndarray | None = None
    ) -> tuple[
        dict[str, np.ndarray], dict[str, np.ndarray], dict[str, np.ndarray], dict[str, np.ndarray], dict[str, Infos]
    ]:
        """One control frame in every world: ``{seat: (N, 1)}`` actions in [-1, 1] (outside is clipped).

        ``worlds`` (a bool mask of N, or indices) steps only those: the others keep their observation, get
        reward 0 and no end, their actions are checked but not applied, and their infos are masked out (``_key``
        False).

        Args:
            actions: ``{seat: (N, 1) actions}`` for both seats, one per world; values outside [-1, 1] are clipped.
            worlds: step only these worlds (a bool mask of N, or indices); None steps all.

        Returns:
            ``(observations, rewards, terminations, truncations, infos)``, each a dict by seat: (N, 8) float32
                observations (a finished world's is its next trial's start under autoreset), (N,) float64 rewards
                (``goal_reward`` at the goal, else ``step_reward``), (N,) bool terminations (the goal) and
                truncations (out of frames), and one batched info object for both seats (``MazeEnv``'s keys, each
                an array of N beside its ``_key`` mask), with ``final_obs`` and ``final_info`` for the worlds
                autoreset.

        Raises:
            ValueError: actions ``check_actions`` refuses, or ``worlds`` that are not a mask or indices of the
                worlds; nothing has moved.
            RuntimeError: ``step`` before ``reset``, or (autoreset off) a world to step that has finished its
                trial and waits for ``reset_worlds``.
        """
        if not self.agents:
            raise RuntimeError("call reset() before step()")
        active = None
        if worlds is not None:
            active = np.zeros(self.num_envs, dtype=bool)
            active[self._indices(worlds)] = True
        waiting = self._done if active is None else self._done & active
        if waiting.any():
            names = np.flatnonzero(waiting).tolist()
            raise RuntimeError(f"worlds {names} have finished their trials: reset_worlds() them first")
        theta, phi, theta_clipped, phi_clipped = check_actions(actions, self.num_envs)
        out = self._worlds.step(theta, phi, active)
        stepped = np.ones(self.num_envs, dtype=bool) if active is None else active
        success, truncated = out.success & stepped, out.truncated & stepped
        reward = trial_reward(success, self._goal_reward, self._step_reward, ARRAYS) * stepped
        info = self._infos(out, theta_clipped & stepped, phi_clipped & stepped, stepped)
        obs = out.obs.copy()
        done = success | truncated
        if done.any():
            if self.autoreset:
                info = self._autoreset(done, obs, info, stepped)
            else:
                self._done |= done
        return (
            self._per_seat(obs),
            {seat: reward.copy() for seat in SEATS},
            {seat: success.copy() for seat in SEATS},
            {seat: truncated.copy() for seat in SEATS},
            {seat: info for seat in SEATS},  # one info object, as both seats' infos are equal
        )

    def _autoreset(self, done: np.ndarray, obs: np.ndarray, info: Infos, stepped: np.ndarray) -> Infos:
        """Reset the finished worlds now; their final observation and info go under final_obs and final_info."""
        worlds = np.flatnonzero(done).tolist()
        final_obs = np.full(self.num_envs, None, dtype=object)
        for i in worlds:
            final_obs[i] = obs[i].copy()
        final_info = _masked(info, done)
        self._worlds.reset(worlds, [None] * len(worlds), [None] * len(worlds))
        out = self._worlds.out
        obs[done] = out.obs[done]
        fresh = self._infos(out, np.zeros(self.num_envs, bool), np.zeros(self.num_envs, bool), stepped)
        merged = _where(done, fresh, info)
        merged.update(final_obs=final_obs, _final_obs=done.copy(), final_info=final_info, _final_info=done.copy())
        return merged

    def _infos(
        self, out: FrameArrays, theta_clipped: np.ndarray, phi_clipped: np.ndarray, present: np.ndarray | None = None
    ) -> Infos:
        n = self.num_envs
        every = np.ones(n, dtype=bool) if present is None else present.copy()
        # MazeEnv's infos for all worlds (copies: out is refilled every frame); a simulated world has no fault.
        info = seat_info(out.frame.copy(), self._worlds.max_frames, out.success & every, out.start_corner.copy(),
                         np.zeros(n, dtype=bool), (theta_clipped.copy(), phi_clipped.copy()),
                         (out.limited[:, 0].copy(), out.limited[:, 1].copy()),
                         (out.applied[:, 0].copy(), out.applied[:, 1].copy()))  # fmt: skip
        return _with_masks(cast(Infos, info), every)

    def _per_seat(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        return {seat: obs.copy() for seat in SEATS}

    def state(self) -> np.ndarray:
        """The global states, (N, 8) float32: what every seat observes (a copy)."""
        return self._worlds.out.obs.copy()

    def close(self) -> None:
        """Nothing is held beyond the worlds' batches, which go with the env; the env takes no steps after this."""
        self._worlds.close()
        self.agents = []


def _with_masks(info: Infos, mask: np.ndarray) -> Infos:
    """Gymnasium's batched info: every key beside a ``_key`` mask of the worlds that have it (one shared array)."""
    result: Infos = {}
    for key, value in info.items():
        result[key] = _with_masks(value, mask) if isinstance(value, dict) else value
        result[f"_{key}"] = mask
    return result


def _masked(info: Infos, mask: np.ndarray) -> Infos:
    """The info of the masked worlds only: the values kept, every ``_key`` mask set to ``mask``."""
    return {
        key: (_masked(value, mask) if isinstance(value, dict) else mask.copy() if key.startswith("_") else value.copy())
        for key, value in info.items()
    }


def _where(mask: np.ndarray, chosen: Infos, other: Infos) -> Infos:
    """Per world, ``chosen``'s value where ``mask`` is set, else ``other``'s (masks stay ``other``'s)."""
    result: Infos = {}
    for key, value in other.items():
        if isinstance(value, dict):
            result[key] = _where(mask, chosen[key], value)
        elif key.startswith("_"):
            result[key] = value
        else:
            result[key] = np.where(mask, chosen[key], value)
    return result


def vector_env(
    num_envs: int,
    config: MazeConfig | Sequence[MazeConfig] | None = None,
    *,
    preset: str | None = None,
    threads: int | None = None,
    autoreset: bool = True,
) -> VectorMazeEnv:
    """N mazes stepped together in one call: ``coplay.vector_env(64, preset="latency")``.

    Args:
        num_envs: how many worlds.
        config: one ``MazeConfig`` for every world, or one per world.
        preset: a name of ``coplay.PRESETS`` instead of ``config``.
        threads: worker threads stepping the worlds (None: one per core, at most ``num_envs``).
        autoreset: start a world's next trial in the step that ends one (Gymnasium's same-step autoreset).

    Returns:
        A ``VectorMazeEnv``: observations, actions and rewards are arrays with the worlds first, per seat.

    Raises:
        ValueError: ``num_envs`` not a positive int, both a config and a preset, or a config list of another length.

    Examples:
        >>> import numpy as np, coplay
        >>> envs = coplay.vector_env(4)
        >>> observations, infos = envs.reset(seed=0)
        >>> observations["tilt_x"].shape
        (4, 8)
        >>> actions = {seat: np.zeros((4, 1), np.float32) for seat in ("tilt_x", "tilt_y")}
        >>> observations, rewards, terminations, truncations, infos = envs.step(actions)
        >>> rewards["tilt_y"].tolist()
        [-1.0, -1.0, -1.0, -1.0]
        >>> envs.close()
    """
    return VectorMazeEnv(num_envs, config, preset=preset, threads=threads, autoreset=autoreset)
