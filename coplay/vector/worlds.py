"""Worlds: N simulated mazes stepped together, each world's frame by the rules ``MazeEnv`` plays.

The worlds of one ``MazeConfig`` are one ``BatchTray`` on ``mujoco.batch`` (its thread pool, the GIL released,
each world's whole integration state kept), and the frame's rules run as array operations over them: the
governor, the delayed commands, the goal watch (``BatchTray``), the frame count and the end of a trial
(``trial_end``), and the observations (with sensor noise, ``sense`` per world, each from its own RNG). They are
the functions ``MazeEnv`` and ``MujocoTray`` play one world by, so a world seeded like a ``MazeEnv`` plays the
same trial bit for bit (``tests/test_vector_env.py``).

Worlds of another config (domain randomisation: other physics per world) form batches of their own, stepped one
after the other: one config per world gives N batches of one world, with no threads across them.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from gymnasium.utils import seeding

from coplay.core.config import MazeConfig
from coplay.env import SEATS
from coplay.env.maze import observation_bound, sense, trial_end, trial_start
from coplay.physics.batch_tray import BatchTray
from coplay.physics.numbers import ARRAYS


@dataclass
class FrameArrays:
    """What one frame of all worlds produced; arrays of N, reused from frame to frame.

    ``Worlds.reset`` writes a reset world's row (its start, frame 0, nothing applied); ``Worlds.step`` the
    rows of the worlds it steps. Copy what you keep: the next frame overwrites them.

    Attributes:
        obs: (N, 8) float32: what the seats observe at the frame's end (the state, or its sensor reading),
            before any reset.
        frame: (N,) int64: control frames of the trial so far.
        success: (N,) bool: the ball is in the goal (and no fault): the trial ends in success.
        truncated: (N,) bool: the trial ends without the goal (out of frames, or a fault).
        applied: (N, 2) float64: the rates (rad/s) the tray carried out, theta then phi.
        limited: (N, 2) bool: the tray's limits changed the commanded rate, theta then phi.
        start_corner: (N,) int64: the trial's start corner, -1 for a trial started from a given state.
    """

    obs: np.ndarray
    frame: np.ndarray
    success: np.ndarray
    truncated: np.ndarray
    applied: np.ndarray
    limited: np.ndarray
    start_corner: np.ndarray

    @classmethod
    def empty(cls, n: int) -> FrameArrays:
        """Arrays for ``n`` worlds: zeros, False, and -1 start corners."""
        return cls(
            obs=np.zeros((n, 8), dtype=np.float32),
            frame=np.zeros(n, dtype=np.int64),
            success=np.zeros(n, dtype=bool),
            truncated=np.zeros(n, dtype=bool),
            applied=np.zeros((n, 2), dtype=np.float64),
            limited=np.zeros((n, 2), dtype=bool),
            start_corner=np.full(n, -1, dtype=np.int64),
        )


def default_threads(num_envs: int) -> int:
    """One thread per core this process may use, no more than there are worlds.

    Args:
        num_envs: the number of worlds.

    Returns:
        The thread count, >= 1: the cores in this process's CPU affinity (else ``os.cpu_count()``), at most
            ``num_envs``.
    """
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(1, min(cores, num_envs))


class _Group:
    """The worlds of one config: their ``BatchTray`` and their indices among all worlds."""

    def __init__(self, config: MazeConfig, worlds: list[int], threads: int) -> None:
        self.config = config
        self.worlds = np.array(worlds, dtype=np.int64)
        self.tray = BatchTray(config, len(worlds), threads=min(threads, len(worlds)))
        self.top = config.limits.max_rate


class Worlds:
    """N mazes: ``configs`` is one ``MazeConfig`` for all or one per world; ``out`` holds the last frame.

    Args:
        configs: each world's maze (N of them; the same object for all is fine).
        threads: MuJoCo's threads stepping each config's worlds (None: ``default_threads(N)``); at most N are used.

    Raises:
        ValueError: no configs, or ``threads`` not a positive int.
    """

    def __init__(self, configs: Sequence[MazeConfig], *, threads: int | None = None) -> None:
        if not configs:
            raise ValueError("a vector env needs at least one world")
        self.n = n = len(configs)
        threads = default_threads(n) if threads is None else threads
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads must be a positive int, got {threads!r}")
        self.threads = min(threads, n)
        self.configs = list(configs)
        by_config: dict[MazeConfig, list[int]] = {}
        for i, config in enumerate(configs):
            by_config.setdefault(config, []).append(i)
        self._groups = [_Group(config, worlds, self.threads) for config, worlds in by_config.items()]
        # Each world's group and its row in that group's batch.
        self._group_of = np.zeros(n, dtype=np.int64)
        self._row_of = np.zeros(n, dtype=np.int64)
        for g, group in enumerate(self._groups):
            self._group_of[group.worlds] = g
            self._row_of[group.worlds] = np.arange(len(group.worlds))
        self.high = np.stack([observation_bound(config) for config in self.configs])  # (N, 8) float32
        self.max_frames = np.array([config.max_frames for config in self.configs])  # (N,): each world's trial length
        # Each world's RNG (sensor noise) and turn of start corners, as a MazeEnv keeps them.
        self._rngs = [seeding.np_random(None)[0] for _ in range(n)]
        self._next_corner = [0] * n
        self.out = FrameArrays.empty(n)

    # -- trials --------------------------------------------------------------------------------

    def reset(self, worlds: Sequence[int], seeds: Sequence[int | None], options: Sequence[dict | None]) -> None:
        """Reset the given worlds (each as ``MazeEnv.reset(seed, options)``); their start goes into ``out.obs``.

        Every world's options are checked before any world is reset.

        Args:
            worlds: the worlds' indices.
            seeds: one seed per world (None: the world's RNG and its turn of start corners go on).
            options: one ``MazeEnv.reset`` options dict (or None) per world.

        Raises:
            ValueError: ``seeds`` or ``options`` of another length than ``worlds``, a world listed twice, or options
                ``MazeEnv.reset`` refuses (no world is reset).
            gymnasium.error.Error: a seed ``MazeEnv.reset`` refuses (a negative one; no world is reset).
        """
        worlds, seeds = list(worlds), list(seeds)
        if len(set(worlds)) != len(worlds):
            raise ValueError(f"each world may be reset once at a time, got {worlds}")
        starts, generators = [], []
        for i, seed, option in zip(worlds, seeds, options, strict=True):  # everything checked before anything moves
            start, corner = trial_start(self.configs[i], option, seed, self._next_corner[i])
            self._groups[self._group_of[i]].tray.check_state(start)
            starts.append((start, corner))
            generators.append(None if seed is None else seeding.np_random(seed)[0])  # refuses a negative seed
        for g, group in enumerate(self._groups):
            mine = [k for k, i in enumerate(worlds) if self._group_of[i] == g]
            group.tray.reset(self._row_of[[worlds[k] for k in mine]], [starts[k][0] for k in mine])
        out = self.out
        for i, generator, (_, corner) in zip(worlds, generators, starts, strict=True):
            if generator is not None:
                self._rngs[i] = generator
            if corner is not None:
                self._next_corner[i] = (corner + 1) % len(self.configs[i].starts)
            out.start_corner[i] = -1 if corner is None else corner
        index = np.array(worlds, dtype=np.int64)
        out.frame[index] = 0
        out.success[index] = out.truncated[index] = False
        out.applied[index] = 0.0
        out.limited[index] = False
        self._observe(index)

    def step(self, theta: np.ndarray, phi: np.ndarray, active: np.ndarray | None = None) -> FrameArrays:
        """One control frame in every world (or the ``active`` ones), for commands already clipped to [-1, 1].

        Args:
            theta: (N,) tilt_x's commands, in [-1, 1] (``check_actions`` makes them).
            phi: (N,) tilt_y's commands, in [-1, 1].
            active: (N,) bool: step only these worlds (None: all); the others' rows of ``out`` stay as they were.

        Returns:
            ``out``, the ``FrameArrays`` the frame was written into (the same object every frame).
        """
        out = self.out
        for group in self._groups:
            worlds = group.worlds if active is None else group.worlds[active[group.worlds]]
            if not worlds.size:
                continue
            rows = self._row_of[worlds]
            frame = group.tray.apply(rows, theta[worlds] * group.top, phi[worlds] * group.top)
            out.frame[worlds] += 1
            out.success[worlds], out.truncated[worlds] = trial_end(
                frame.in_goal, False, out.frame[worlds], self.max_frames[worlds], ARRAYS
            )
            out.applied[worlds], out.limited[worlds] = frame.applied, frame.limited
            self._observe_group(group, worlds)
        return out

    def _observe(self, worlds: np.ndarray) -> None:
        """Write what the seats observe of the worlds' states into ``out.obs``."""
        for g, group in enumerate(self._groups):
            self._observe_group(group, worlds if len(self._groups) == 1 else worlds[self._group_of[worlds] == g])

    def _observe_group(self, group: _Group, worlds: np.ndarray) -> None:
        """``sense`` of the worlds of one group, as ``MazeEnv`` senses its one world."""
        out = self.out
        states = group.tray.state[self._row_of[worlds]]
        if group.config.senses_exactly:
            out.obs[worlds] = states  # float64 to float32, as MazeEnv's np.array(state, dtype=float32)
            return
        for i, state in zip(worlds.tolist(), states, strict=True):
            high = self.high[i]
            out.obs[i] = sense(group.config, state, int(out.frame[i]), out.obs[i], self._rngs[i], -high, high)

    def close(self) -> None:
        """Nothing to release: MuJoCo's batches go with their last reference."""


def check_actions(actions: object, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Both seats' (N, 1) actions as float64 commands clipped to [-1, 1], and which were clipped.

    ValueError naming the seat and the first bad world for anything else: a missing or unknown seat,
    a wrong shape, or a value that is not finite. Nothing has moved when it is raised.

    Args:
        actions: ``{seat: actions}`` for both seats, each (N, 1) (or (N,)) numbers, one per world.
        n: the number of worlds, N.

    Returns:
        ``(theta, phi, theta_clipped, phi_clipped)``: tilt_x's and tilt_y's (N,) float64 commands clipped to
            [-1, 1], and (N,) bool: where each was outside [-1, 1].

    Raises:
        ValueError: not a dict, an unknown or missing seat, actions that are not numbers, of another shape, or
            not finite.
    """
    if not isinstance(actions, dict):
        raise ValueError(f"actions must be a dict of seat -> (N, 1) array, got {type(actions).__name__}")
    x, y = actions.get("tilt_x"), actions.get("tilt_y")
    if (  # the common case in one pass: two float arrays of (N, 1), all finite
        len(actions) == 2
        and isinstance(x, np.ndarray)
        and isinstance(y, np.ndarray)
        and x.shape == y.shape == (n, 1)
        and x.dtype.kind == y.dtype.kind == "f"
    ):
        both = np.concatenate((x, y), axis=1).astype(np.float64)
        if np.isfinite(both).all():
            inside = np.clip(both, -1.0, 1.0)
            changed = inside != both
            return inside[:, 0], inside[:, 1], changed[:, 0], changed[:, 1]
    unknown = sorted(set(actions) - set(SEATS), key=str)
    if unknown:
        raise ValueError(f"unknown seat(s) {unknown} in actions; the seats are {list(SEATS)}")
    commands, clipped = [], []
    for seat in SEATS:
        if seat not in actions:
            raise ValueError(f"no actions for seat {seat!r}; step() needs (N, 1) arrays for each of {list(SEATS)}")
        try:
            raw = np.asarray(actions[seat], dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"actions for seat {seat!r} are not numeric") from None
        if raw.shape == (n,):
            raw = raw[:, None]
        if raw.shape != (n, 1):
            raise ValueError(f"actions for seat {seat!r} must have shape ({n}, 1), got {raw.shape}")
        bad = ~np.isfinite(raw[:, 0])
        if bad.any():
            world = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"action for seat {seat!r} in world {world} is {raw[world, 0]}; actions must be finite"
                + (f" ({int(bad.sum())} worlds)" if bad.sum() > 1 else "")
            )
        column = raw[:, 0]
        commands.append(np.clip(column, -1.0, 1.0))
        clipped.append(np.abs(column) > 1.0)
    return commands[0], commands[1], clipped[0], clipped[1]
