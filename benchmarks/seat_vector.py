"""Frames/s of SeatVectorEnv with a scripted partner, against the same run at an earlier commit.

One measurement: ``SeatVectorEnv(N, batched_partner(SPEC, N))`` (the agent's seat tilt_x, random actions), reset
with seed 0, then F frames timed, autoresets included. Each measurement runs in a child process; with
``--baseline REV`` the same measurement also runs on a git worktree of REV (this repository's commit REV, its
code alone: the installed packages are this checkout's), in interleaved rounds, the best of each kept. Prints
JSON: frames/s of each and ``speedup`` = the baseline's time / this tree's. Issue 29's target: at N = 64 with
``scripted:P3``, a speedup of at least 3 over the commit before it (87d40ed).

    python benchmarks/seat_vector.py [--num-envs 64] [--spec scripted:P3] [--frames 300] [--rounds 3]
                                     [--baseline 87d40ed]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine  # noqa: E402


def measure(num_envs: int, spec: str, frames: int) -> float:
    """Seconds for ``frames`` frames of the seat vector env (in this process, whichever coplay it imports)."""
    import numpy as np

    from coplay.play.seat_vector import SeatVectorEnv
    from partners.batched import batched_partner

    env = SeatVectorEnv(num_envs, batched_partner(spec, num_envs, seat="tilt_y"), seat="tilt_x")
    actions = np.random.default_rng(0).uniform(-1, 1, (frames, num_envs, 1)).astype(np.float32)
    env.reset(seed=0)
    began = time.perf_counter()
    for action in actions:
        env.step(action)
    seconds = time.perf_counter() - began
    env.close()
    return seconds


def child(tree: Path, args: argparse.Namespace) -> float:
    """One measurement in a fresh process importing coplay from ``tree``."""
    command = [sys.executable, __file__, "--measure", "--num-envs", str(args.num_envs), "--spec", args.spec,
               "--frames", str(args.frames)]  # fmt: skip
    environment = {**os.environ, "PYTHONPATH": str(tree)}
    result = subprocess.run(command, cwd=tree, env=environment, capture_output=True, text=True, check=True)
    return float(result.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--spec", default="scripted:P3", help="the partner, as batched_partner reads it")
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--rounds", type=int, default=3, help="best of this many interleaved rounds of each")
    parser.add_argument("--baseline", help="a commit of this repository to time in the same run")
    parser.add_argument("--measure", action="store_true", help=argparse.SUPPRESS)  # a child's one measurement
    args = parser.parse_args()
    if args.measure:
        print(measure(args.num_envs, args.spec, args.frames))
        return
    trees = {"this": ROOT}
    with tempfile.TemporaryDirectory() as scratch:
        if args.baseline:
            trees["baseline"] = Path(scratch) / "baseline"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(trees["baseline"]),
                            args.baseline], check=True, capture_output=True)  # fmt: skip
        try:
            runs: dict[str, list[float]] = {name: [] for name in trees}
            for _ in range(args.rounds):
                for name, tree in trees.items():
                    runs[name].append(child(tree, args))
        finally:
            if args.baseline:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(trees["baseline"])],
                               check=False, capture_output=True)  # fmt: skip
    frames = args.num_envs * args.frames
    best = {name: min(seconds) for name, seconds in runs.items()}
    result = {
        "benchmark": "seat_vector",
        "num_envs": args.num_envs,
        "spec": args.spec,
        "frames": args.frames,
        "cores": len(os.sched_getaffinity(0)),
        "baseline": args.baseline,
        "frames_per_s": {name: round(frames / seconds) for name, seconds in best.items()},
        "machine": machine(),
    }
    if args.baseline:
        result["speedup"] = round(best["baseline"] / best["this"], 3)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
