"""How often two players acting at random reach the goal: why an agent whose mean action drifts stops finding it.

    python tools/random_play.py --trials 150 -- 0,0.9 0.5,0.9 -0.5,0.9  (-- before a negative LOC)

Each LOC,SCALE plays ``--trials`` trials of ``MazeEnv`` (the paper's maze, the starts in turn) with both seats
acting ``tanh(LOC + SCALE * N(0, 1))``, a fresh draw every control frame: the untrained SAC actor's play is LOC 0
and SCALE about 0.9 (its log-std starts near -0.1). Prints one JSON object: the goal rate and its 95% Wilson
interval for each. Used in docs/training.md#why-runs-fail.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from coplay.env import MazeEnv


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The 95% Wilson score interval of a binomial proportion."""
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


def goal_rate(env: MazeEnv, loc: float, scale: float, trials: int, seed: int) -> int:
    rng = np.random.default_rng(seed)
    reached = 0
    for trial in range(trials):
        env.reset(seed=seed + trial)
        while True:
            action = np.tanh(loc + scale * rng.standard_normal(2)).astype(np.float32)
            _, _, terminated, truncated, info = env.step({"tilt_x": action[:1], "tilt_y": action[1:]})
            if terminated["tilt_x"] or truncated["tilt_x"]:
                reached += bool(info["tilt_x"]["success"])
                break
    return reached


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("policies", nargs="+", metavar="LOC,SCALE")
    parser.add_argument("--trials", type=int, default=150)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    env = MazeEnv()
    results = []
    for policy in args.policies:
        loc, scale = (float(x) for x in policy.split(","))
        reached = goal_rate(env, loc, scale, args.trials, args.seed)
        low, high = wilson(reached, args.trials)
        results.append({"loc": loc, "scale": scale, "trials": args.trials, "goal": reached,
                        "rate": reached / args.trials, "ci95": [round(low, 3), round(high, 3)]})  # fmt: skip
    env.close()
    print(json.dumps({"random_play": results}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
