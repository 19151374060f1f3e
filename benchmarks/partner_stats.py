"""How hard the maze is and how much it needs both players, in numbers: scripted pairings over many trials.

Success rate alone separates players poorly (a random partner's jiggling lets
an expert through surprisingly often), so each row also has the mean score and
its standard error. Prints one JSON object.

    python benchmarks/partner_stats.py [--trials 100] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine  # noqa: E402

import coplay  # noqa: E402
from coplay.play import Summary, run_trials  # noqa: E402
from partners import make_partner  # noqa: E402

PAIRINGS = [
    ("scripted:expert", "scripted:expert"),
    ("scripted:expert", "zero"),
    ("zero", "scripted:expert"),
    ("scripted:expert", "random"),
    ("random", "scripted:expert"),
    ("scripted:intermediate", "scripted:intermediate"),
    ("scripted:novice", "scripted:novice"),
    ("scripted:expert", "scripted:novice"),
    ("waypoint:noise=0.1", "waypoint:noise=0.1"),
    ("waypoint:noise=0.1", "zero"),
    ("zero", "waypoint:noise=0.1"),
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    env = coplay.parallel_env()
    rows = []
    t0 = time.perf_counter()
    for tilt_x, tilt_y in PAIRINGS:
        partners = {
            "tilt_x": make_partner(tilt_x, env.config, seat="tilt_x"),
            "tilt_y": make_partner(tilt_y, env.config, seat="tilt_y"),
        }
        s = Summary.of(run_trials(env, partners, args.trials, seed=args.seed))
        rows.append(
            {
                "tilt_x": tilt_x,
                "tilt_y": tilt_y,
                "trials": s.trials,
                "success_rate": round(s.success_rate, 3),
                "mean_score": round(s.mean_score, 1),
                "score_sem": None if math.isnan(s.score_sem) else round(s.score_sem, 1),
                "mean_frames": round(s.mean_frames, 1),
            }
        )
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)  # progress
    print(
        json.dumps(
            {
                "benchmark": "partner_stats",
                "seed": args.seed,
                "seconds": round(time.perf_counter() - t0, 1),
                "pairings": rows,
                "machine": machine(),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
