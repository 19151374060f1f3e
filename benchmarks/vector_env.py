"""Aggregate frames/s of the batched mazes (coplay.vector_env) against bare mujoco.batch and the worlds before it.

For N worlds and T threads (1 and 2), one run plays F frames of random actions in every world (no world reaches
its time limit, so no resets are timed), and times in this process, taking turns 10 frames at a time (the
machine's speed drifts by tens of percent within a minute; so it falls on all three alike):

- ``vector_T``: ``coplay.vector_env(N, threads=T)``'s ``step``: the actions checked, the frame's rules, the infos;
- ``bare_T``: the physics alone, ``mujoco.batch.Batch(model, N, nthread=T).step(nstep=steps_per_frame)`` of the
  same worlds from the same starts with the rates the vector run applied: no rules, no Python per world;
- ``threaded_T``: the worlds as they were before issue 29 (``_threaded_worlds.py``: a ``MazeEnv`` per world on a
  thread pool), stepped through ``MazeEnv.advance`` with the same actions: the baseline.

Printed as JSON per N, then all together: frames/s of each (the median of the rounds); ``overhead_T`` = vector_T's
time / bare_T's - 1; ``threads_speedup`` = vector_1's time / vector_2's (and the same for bare); ``vs_threaded`` =
threaded_2's time / vector_2's; each ratio the median of the rounds' ratios. Issue 29's targets: at N >= 64
overhead at most 0.10 and threads_speedup at least 1.7, and at N = 64 vs_threaded at least 1.5.

    python benchmarks/vector_env.py [--frames 150] [--sizes 16 64 256] [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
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
from coplay.vector import vector_env  # noqa: E402


def _actions(n: int, frames: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, size=(frames, n, 2)).astype(np.float32)


def interleaved(n: int, threads: int, actions: np.ndarray, config: MazeConfig, block: int) -> dict[str, float]:
    """Seconds of ``vector``, ``bare`` and ``threaded`` for the frames, the three taking turns ``block`` frames
    at a time, so that the machine's drifting speed falls on all three alike.

    In each turn the vector env steps its frames (from a reset with seed 0), then the bare batch the same frames
    with the rates the vector env applied, then the threaded worlds the same actions. Blocks of several frames,
    not single frames: each kind's own threads are then rarely still winding down as the next kind starts.
    """
    vector = vector_env(n, config, threads=threads)
    vector.reset(seed=0)
    start = BatchTray(config, n)  # every world at corner 0, at rest: where the reset with seed 0 puts them
    bare = mujoco.batch.Batch(start.model, n, nthread=threads)
    bare.bind("qpos")[:], bare.bind("qvel")[:] = start.batch.bind("qpos"), start.batch.bind("qvel")
    ctrl, steps = bare.bind("ctrl"), config.steps_per_frame
    threaded = ThreadedWorlds(n, threads=threads)
    threaded.reset(seed=0)
    spent = dict.fromkeys(("vector", "bare", "threaded"), 0.0)
    clock = time.perf_counter
    for first in range(0, len(actions), block):
        turn = actions[first : first + block]
        rates = np.zeros((len(turn), n, 2))
        began = clock()
        for f, a in enumerate(turn):
            _, _, _, _, infos = vector.step({"tilt_x": a[:, :1], "tilt_y": a[:, 1:]})
            rates[f, :, 0], rates[f, :, 1] = (
                infos["tilt_x"]["applied_rate_tilt_x"],
                infos["tilt_x"]["applied_rate_tilt_y"],
            )
        spent["vector"] += clock() - began
        began = clock()
        for held in rates:
            ctrl[:] = held
            bare.step(nstep=steps)
        spent["bare"] += clock() - began
        commands = turn.astype(np.float64)
        began = clock()
        for c in commands:
            threaded.step(c[:, 0], c[:, 1])
        spent["threaded"] += clock() - began
    vector.close()
    threaded.close()
    return spent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=150, help="frames per world (under a trial's 200)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[16, 64, 256])
    parser.add_argument("--repeat", type=int, default=5, help="rounds of each (the median kept)")
    parser.add_argument("--block", type=int, default=10, help="frames each kind plays in its turn")
    args = parser.parse_args()
    config = MazeConfig()
    cores = len(os.sched_getaffinity(0))
    results = []
    for n in args.sizes:
        actions = _actions(n, args.frames, seed=n)
        frames = n * args.frames
        runs: dict[str, list[float]] = {}
        for _ in range(args.repeat):
            for t in (1, 2):
                for name, seconds in interleaved(n, t, actions, config, args.block).items():
                    runs.setdefault(f"{name}_{t}", []).append(seconds)
        median = {name: statistics.median(seconds) for name, seconds in runs.items()}
        ratio = {  # per round, then the median: each round's three ran side by side
            key: statistics.median(a / b for a, b in zip(runs[top], runs[bottom], strict=True))
            for key, (top, bottom) in {
                "overhead_1": ("vector_1", "bare_1"),
                "overhead_2": ("vector_2", "bare_2"),
                "threads_speedup": ("vector_1", "vector_2"),
                "bare_threads_speedup": ("bare_1", "bare_2"),
                "vs_threaded": ("threaded_2", "vector_2"),
            }.items()
        }
        results.append(
            {
                "num_envs": n,
                "frames_per_s": {name: round(frames / seconds) for name, seconds in median.items()},
                **{key: round(value - 1 if key.startswith("overhead") else value, 3) for key, value in ratio.items()},
            }
        )
        print(json.dumps(results[-1]), flush=True)
    summary = {"benchmark": "vector_env", "cores": cores, "frames": args.frames, "machine": machine()}
    print(json.dumps({**summary, "results": results}))


if __name__ == "__main__":
    main()
