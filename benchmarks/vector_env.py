"""Aggregate frames/s of the batched mazes (coplay.vector_env) against bare mujoco.batch and the worlds before it.

For N worlds and T threads (1 and 2), one run plays F frames of random actions in every world (no world reaches
its time limit, so no resets are timed), and times in this process, in interleaved rounds (the best of each kept):

- ``vector_T``: ``coplay.vector_env(N, threads=T)``'s ``step``: the actions checked, the frame's rules, the infos;
- ``bare_T``: the physics alone, ``mujoco.batch.Batch(model, N, nthread=T).step(nstep=steps_per_frame)`` of the
  same worlds from the same starts with the rates the vector run applied: no rules, no Python per world;
- ``threaded_T``: the worlds as they were before issue 29 (``_threaded_worlds.py``: a ``MazeEnv`` per world on a
  thread pool), stepped through ``MazeEnv.advance`` with the same actions: the baseline.

Printed as JSON per N, then all together: frames/s of each; ``overhead_T`` = vector_T's time / bare_T's - 1;
``threads_speedup`` = vector_1's time / vector_2's (and the same for bare); ``vs_threaded`` = threaded_2's time /
vector_2's. Issue 29's targets: at N >= 64 overhead at most 0.10, threads_speedup at least 1.7, and at N = 64
vs_threaded at least 1.5.

    python benchmarks/vector_env.py [--frames 150] [--sizes 16 64 256] [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import mujoco
import mujoco.batch
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine  # noqa: E402
from _threaded_worlds import ThreadedWorlds  # noqa: E402

from coplay import MazeConfig  # noqa: E402
from coplay.physics.batch_tray import BatchTray  # noqa: E402
from coplay.vector import VectorMazeEnv, vector_env  # noqa: E402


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


def time_bare(batch: mujoco.batch.Batch, start: BatchTray, applied: np.ndarray, steps: int) -> float:
    """The same worlds' physics alone: one ``Batch.step`` a frame, from the vector run's starts, its rates held."""
    batch.bind("qpos")[:], batch.bind("qvel")[:] = start.batch.bind("qpos"), start.batch.bind("qvel")
    ctrl = batch.bind("ctrl")
    began = time.perf_counter()
    for rates in applied:
        ctrl[:] = rates
        batch.step(nstep=steps)
    return time.perf_counter() - began


def time_threaded(worlds: ThreadedWorlds, actions: np.ndarray) -> float:
    worlds.reset(seed=0)
    began = time.perf_counter()
    for a in actions:
        worlds.step(a[:, 0].astype(np.float64), a[:, 1].astype(np.float64))
    return time.perf_counter() - began


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=150, help="frames per world (under a trial's 200)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[16, 64, 256])
    parser.add_argument("--repeat", type=int, default=5, help="best of this many interleaved rounds of each")
    args = parser.parse_args()
    config = MazeConfig()
    cores = len(os.sched_getaffinity(0))
    results = []
    for n in args.sizes:
        actions = _actions(n, args.frames, seed=n)
        frames = n * args.frames
        start = BatchTray(config, n)  # every world at corner 0, at rest: where vector_env's reset(seed=0) puts them
        envs = {t: vector_env(n, config, threads=t) for t in (1, 2)}
        bares = {t: mujoco.batch.Batch(start.model, n, nthread=t) for t in (1, 2)}
        threaded = {t: ThreadedWorlds(n, threads=t) for t in (1, 2)}
        runs: dict[str, list[float]] = {}
        for _ in range(args.repeat):  # interleaved rounds: the machine's speed drifts
            for t in (1, 2):
                seconds, applied = time_vector(envs[t], actions)
                runs.setdefault(f"vector_{t}", []).append(seconds)
                runs.setdefault(f"bare_{t}", []).append(time_bare(bares[t], start, applied, config.steps_per_frame))
                runs.setdefault(f"threaded_{t}", []).append(time_threaded(threaded[t], actions))
        for t in (1, 2):
            envs[t].close()
            threaded[t].close()
        best = {name: min(seconds) for name, seconds in runs.items()}
        results.append(
            {
                "num_envs": n,
                "frames_per_s": {name: round(frames / seconds) for name, seconds in best.items()},
                "overhead_1": round(best["vector_1"] / best["bare_1"] - 1, 4),
                "overhead_2": round(best["vector_2"] / best["bare_2"] - 1, 4),
                "threads_speedup": round(best["vector_1"] / best["vector_2"], 3),
                "bare_threads_speedup": round(best["bare_1"] / best["bare_2"], 3),
                "vs_threaded": round(best["threaded_2"] / best["vector_2"], 3),
            }
        )
        print(json.dumps(results[-1]), flush=True)
    summary = {"benchmark": "vector_env", "cores": cores, "frames": args.frames, "machine": machine()}
    print(json.dumps({**summary, "results": results}))


if __name__ == "__main__":
    main()
