"""Worlds: N simulated mazes stepped together, each a ``MazeEnv`` of its own, on a reused thread pool.

Each world is a ``MazeEnv`` on a ``MujocoTray``, stepped through the env's own
rules (``MazeEnv.advance``), so a world seeded like a ``MazeEnv`` plays the same
trial bit for bit. MuJoCo's ``mj_step`` releases the GIL, so T threads, each
owning a fixed slice of the worlds, step T slices at once.

Why not ``mujoco.rollout``: a rollout starts every world from a state vector,
and the states it can take and return (``mjSTATE_FULLPHYSICS``) leave out the
solver's warm start, so each 200 ms frame would start its first physics step
cold. The Newton solver then converges to a slightly different contact force,
and the trajectories drift from ``MazeEnv``'s within a trial. Persistent
``MjData`` per world keeps the warm start; ``benchmarks/vector_env.py``
measures both.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor, wait
from dataclasses import dataclass

import mujoco
import numpy as np

from coplay.core.config import MazeConfig
from coplay.env import SEATS, MazeEnv
from coplay.physics.mujoco_tray import MujocoTray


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


class Worlds:
    """N mazes, each its own ``MazeEnv``: ``configs`` is one ``MazeConfig`` for all or one per world.

    Worlds of one config share its ``MjModel``. With more than one thread, each owns a fixed slice of the
    worlds; ``out`` holds what the last ``reset`` or ``step`` wrote.

    Args:
        configs: each world's maze (N of them; the same object for all is fine).
        threads: worker threads stepping the worlds (None: ``default_threads(N)``); at most N are used.

    Raises:
        ValueError: no configs, or ``threads`` not a positive int.
    """

    def __init__(self, configs: Sequence[MazeConfig], *, threads: int | None = None) -> None:
        if not configs:
            raise ValueError("a vector env needs at least one world")
        # Worlds of one config share its MjModel (MuJoCo only reads it): less memory, fewer cache misses.
        models: dict[MazeConfig, mujoco.MjModel] = {}
        self.envs = []
        for config in configs:
            tray = MujocoTray(config, model=models.get(config))
            models.setdefault(config, tray.model)
            self.envs.append(MazeEnv(backend=tray))
        self.n = n = len(self.envs)
        threads = default_threads(n) if threads is None else threads
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads must be a positive int, got {threads!r}")
        self.threads = min(threads, n)
        bounds = np.linspace(0, n, self.threads + 1).round().astype(int).tolist()
        self._slices = [range(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
        self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="coplay-worlds") if self.threads > 1 else None
        self.out = FrameArrays.empty(n)

    # -- trials --------------------------------------------------------------------------------

    def reset(self, worlds: Sequence[int], seeds: Sequence[int | None], options: Sequence[dict | None]) -> None:
        """Reset the given worlds (each as ``MazeEnv.reset(seed, options)``); their start goes into ``out.obs``.

        Args:
            worlds: the worlds' indices.
            seeds: one seed per world (None: the world's RNG and its turn of start corners go on).
            options: one ``MazeEnv.reset`` options dict (or None) per world.

        Raises:
            ValueError: ``seeds`` or ``options`` of another length than ``worlds``, or options ``MazeEnv.reset``
                refuses (the worlds before that one are reset).
        """
        out = self.out
        for i, seed, option in zip(worlds, seeds, options, strict=True):
            env = self.envs[i]
            obs, info = env.reset(seed=seed, options=option)
            out.obs[i] = obs["tilt_x"]
            out.frame[i] = 0
            out.success[i] = out.truncated[i] = False
            out.applied[i] = 0.0
            out.limited[i] = False
            corner = info["tilt_x"]["start_corner"]
            out.start_corner[i] = -1 if corner is None else corner

    def step(self, theta: np.ndarray, phi: np.ndarray, active: np.ndarray | None = None) -> FrameArrays:
        """One control frame in every world (or the ``active`` ones), for commands already clipped to [-1, 1].

        An error in a world's step is raised here once every slice has finished its frame.

        Args:
            theta: (N,) tilt_x's commands, in [-1, 1] (``check_actions`` makes them).
            phi: (N,) tilt_y's commands, in [-1, 1].
            active: (N,) bool: step only these worlds (None: all); the others' rows of ``out`` stay as they were.

        Returns:
            ``out``, the ``FrameArrays`` the frame was written into (the same object every frame).
        """
        theta_list, phi_list = theta.tolist(), phi.tolist()
        slices = self._slices if active is None else [[i for i in s if active[i]] for s in self._slices]
        if self._pool is None:
            for worlds in slices:
                self._step_slice(worlds, theta_list, phi_list)
        else:
            futures = [self._pool.submit(self._step_slice, s, theta_list, phi_list) for s in slices]
            wait(futures)  # every slice ends before a world's error is raised here
            for future in futures:
                future.result()
        return self.out

    def _step_slice(self, worlds: range | list[int], theta: list[float], phi: list[float]) -> None:
        # Plain lists while the GIL is shared, numpy writes at the end: the slices' Python runs interleaved.
        states, numbers = [], []
        envs = self.envs
        for i in worlds:
            env = envs[i]
            result, success, truncated, observation, frame = env.advance(theta[i], phi[i])
            applied, limited = result.applied, result.limited
            states.append(observation)  # what the seats observe: the state, or its sensor reading
            numbers.append((frame, success, truncated, applied[0], applied[1], limited[0], limited[1]))
        if not states:
            return
        out = self.out
        rows = slice(worlds.start, worlds.stop) if isinstance(worlds, range) else worlds
        out.obs[rows] = states
        columns = list(zip(*numbers, strict=True))
        out.frame[rows], out.success[rows], out.truncated[rows] = columns[0], columns[1], columns[2]
        out.applied[rows, 0], out.applied[rows, 1] = columns[3], columns[4]
        out.limited[rows, 0], out.limited[rows, 1] = columns[5], columns[6]

    def state(self, i: int) -> np.ndarray:
        """World ``i``'s state as ``MazeEnv.state`` gives it: the 8 float32s every seat observes (a copy)."""
        return self.envs[i].state()

    def close(self) -> None:
        """Stop the thread pool and close every world."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        for env in self.envs:
            env.close()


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
