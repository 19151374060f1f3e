"""Aggregate frames/s of the batched mazes (coplay.vector_env) against one MazeEnv and bare MuJoCo.

For N worlds and T threads, one run plays F frames of random actions in every
world (no world reaches its time limit, so no resets are timed). The same
command then times, in this process:

- ``bare``: the same worlds' ``mj_step(nstep=steps_per_frame)`` loop on one
  thread, from the same starts, with the rates the vector run applied: the
  physics alone, no rules, no Python per step;
- ``maze_env``: one ``MazeEnv`` stepped F x N times (the rate before this issue);
- ``rollout``: ``mujoco.rollout`` on a reused pool stepping all N worlds one
  frame per call from their full physics states (what the vector env does not
  use: it cannot carry the solver's warm start from frame to frame).

Printed as JSON: frames/s for each, ``overhead`` = bare rate / vector rate - 1
on one thread, and ``threads_speedup`` = 2-thread rate / 1-thread rate.

    python benchmarks/vector_env.py [--frames 200] [--sizes 1 16 64 256] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import mujoco
import numpy as np
from mujoco import rollout

import coplay
from coplay.vector import VectorMazeEnv, vector_env


def _actions(n: int, frames: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, size=(frames, n, 2)).astype(np.float32)


def time_vector(env: VectorMazeEnv, actions: np.ndarray) -> tuple[float, np.ndarray]:
    """Seconds for the frames from a reset with seed 0, and the rates the worlds applied (frames, N, 2)."""
    env.reset(seed=0)
    applied = np.zeros(actions.shape, dtype=np.float64)
    began = time.perf_counter()
    for f, a in enumerate(actions):
        _, _, _, _, infos = env.step({"tilt_x": a[:, :1], "tilt_y": a[:, 1:]})
        info = infos["tilt_x"]
        applied[f, :, 0], applied[f, :, 1] = info["applied_rate_tilt_x"], info["applied_rate_tilt_y"]
    return time.perf_counter() - began, applied


def time_bare(env: VectorMazeEnv, applied: np.ndarray) -> float:
    """The same worlds' physics only: mj_step over each world's MjData, one thread, from the same starts."""
    env.reset(seed=0)
    scenes = [world.tray.scene() for world in env.envs]
    steps = env.configs[0].steps_per_frame
    began = time.perf_counter()
    for rates in applied:
        for (model, data), (theta, phi) in zip(scenes, rates.tolist(), strict=True):
            data.ctrl[0], data.ctrl[1] = theta, phi
            mujoco.mj_step(model, data, nstep=steps)
    return time.perf_counter() - began


def time_maze_env(frames: int, actions: np.ndarray) -> float:
    env = coplay.MazeEnv()
    env.reset(seed=0)
    flat = actions.reshape(-1, 2)[:frames]
    began = time.perf_counter()
    for a in flat:
        _, _, terminated, truncated, _ = env.step({"tilt_x": a[:1], "tilt_y": a[1:]})
        if terminated["tilt_x"] or truncated["tilt_x"]:
            env.reset()
    return time.perf_counter() - began


def time_rollout(env: VectorMazeEnv, threads: int, applied: np.ndarray) -> float:
    """mujoco.rollout, one call per frame for all N worlds from their states, on a reused pool."""
    env.reset(seed=0)
    n = env.num_envs
    model, _ = env.envs[0].tray.scene()
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS.value
    state = np.zeros((n, mujoco.mj_stateSize(model, spec)))
    for i, world in enumerate(env.envs):
        mujoco.mj_getState(*world.tray.scene(), state[i], spec)
    steps = env.configs[0].steps_per_frame
    datas = [mujoco.MjData(model) for _ in range(threads)]
    began = time.perf_counter()
    with rollout.Rollout(nthread=threads) as pool:
        for rates in applied:
            control = np.repeat(rates[:, None, :], steps, axis=1)
            states, _ = pool.rollout(model, datas, state, control, nstep=steps)
            state = states[:, -1, :]
    return time.perf_counter() - began


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=150, help="frames per world (under a trial's 200)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 16, 64, 256])
    parser.add_argument("--repeat", type=int, default=5, help="best of this many interleaved rounds of each")
    args = parser.parse_args()
    cores = len(os.sched_getaffinity(0))
    results = []
    for n in args.sizes:
        actions = _actions(n, args.frames, seed=n)
        frames = n * args.frames
        runs: dict[str, list[float]] = {}
        envs = {threads: vector_env(n, threads=threads) for threads in (1, 2)}
        for _ in range(args.repeat):  # interleaved rounds, the best of each kept: the machine's speed drifts
            for threads, env in envs.items():
                seconds, applied = time_vector(env, actions)
                runs.setdefault(f"vector_{threads}", []).append(seconds)
            runs.setdefault("bare", []).append(time_bare(envs[1], applied))
            runs.setdefault("maze_env", []).append(time_maze_env(frames, actions))
            for threads in (1, 2):
                runs.setdefault(f"rollout_{threads}", []).append(time_rollout(envs[1], threads, applied))
        for env in envs.values():
            env.close()
        best = {name: min(seconds) for name, seconds in runs.items()}
        rate = {name: round(frames / seconds) for name, seconds in best.items()}
        results.append(
            {
                "num_envs": n,
                "frames_per_s": rate,
                "overhead_over_bare": round(best["vector_1"] / best["bare"] - 1, 4),
                "threads_speedup": round(best["vector_1"] / best["vector_2"], 3),
                "vs_maze_env": round(best["maze_env"] / best["vector_2"], 3),
            }
        )
        print(json.dumps(results[-1]), flush=True)
    print(json.dumps({"benchmark": "vector_env", "cores": cores, "frames": args.frames, "results": results}))


if __name__ == "__main__":
    main()
