"""The vector env's worlds before mujoco.batch (issue 29's baseline): one ``MazeEnv`` per world, stepped through
``MazeEnv.advance`` by a thread pool, each thread a fixed slice of the worlds.

Kept here only so that ``benchmarks/vector_env.py`` can time "today's worlds" in the same run as the new ones.
``mj_step`` releases the GIL, but every world's frame rules ran as Python under it, which is what the batched
worlds replace.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor, wait

import numpy as np

import coplay


class ThreadedWorlds:
    """N ``MazeEnv`` worlds of the default maze on ``threads`` threads; ``step`` plays one frame in every world."""

    def __init__(self, n: int, threads: int) -> None:
        self.envs = [coplay.MazeEnv() for _ in range(n)]
        self.threads = min(threads, n)
        bounds = np.linspace(0, n, self.threads + 1).round().astype(int).tolist()
        self._slices = [range(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        self.obs = np.zeros((n, 8), dtype=np.float32)

    def reset(self, seed: int) -> None:
        for i, env in enumerate(self.envs):
            self.obs[i] = env.reset(seed=seed + i)[0]["tilt_x"]

    def step(self, theta: np.ndarray, phi: np.ndarray) -> None:
        theta_list, phi_list = theta.tolist(), phi.tolist()
        if self._pool is None:
            self._step_slice(self._slices[0], theta_list, phi_list)
            return
        futures = [self._pool.submit(self._step_slice, s, theta_list, phi_list) for s in self._slices]
        wait(futures)
        for future in futures:
            future.result()

    def _step_slice(self, worlds: range, theta: list[float], phi: list[float]) -> None:
        states = []
        for i in worlds:
            states.append(self.envs[i].advance(theta[i], phi[i]).observation)
        self.obs[worlds.start : worlds.stop] = states

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
