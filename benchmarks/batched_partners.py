"""A batched partner's act for N worlds against N separate partners (``PartnerPerWorld``), in the same process.

For each spec: ``batched_partner(SPEC, N)`` and N partners from ``make_partner(SPEC)``, both reset with the same
seeds, act on the same (N, 8) observations (a ball near the start, moving), rounds of F frames taking turns; the
best round of each is kept. Prints one JSON line per spec: ms per frame for all N worlds, and ``speedup`` = the
separate partners' time / the batched one's. The partner alone, without physics: ``seat_vector.py`` times the
whole env.

    python benchmarks/batched_partners.py [--num-envs 64] [--specs scripted:P3 adaptive:P1 waypoint]
                                          [--frames 150] [--rounds 5]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine  # noqa: E402


def seconds_per_frame(partner, observations: np.ndarray, frames: int) -> float:
    began = time.perf_counter()
    for _ in range(frames):
        partner.act(observations)
    return (time.perf_counter() - began) / frames


def main() -> None:
    from coplay.play.seat_vector import PartnerPerWorld
    from partners.batched import batched_partner
    from partners.registry import make_partner

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--specs", nargs="+", default=["scripted:P3", "adaptive:P1", "waypoint"])
    parser.add_argument("--frames", type=int, default=150, help="frames in a round")
    parser.add_argument("--rounds", type=int, default=5, help="best of this many rounds of each, taking turns")
    args = parser.parse_args()
    n = args.num_envs
    rng = np.random.default_rng(0)
    observations = np.zeros((n, 8), np.float32)
    observations[:, :2] = [-0.2, 0.2] + 0.02 * rng.standard_normal((n, 2))  # near the start corner
    observations[:, 2:4] = 0.05 * rng.standard_normal((n, 2))  # moving: waiting people start to play
    for spec in args.specs:
        separate = PartnerPerWorld([make_partner(spec) for _ in range(n)])
        kinds = {"batched": batched_partner(spec, n), "separate": separate}
        best = dict.fromkeys(kinds, float("inf"))
        for _ in range(args.rounds):
            for name, partner in kinds.items():
                partner.reset("tilt_y", range(n), range(n))  # a trial's start: both play from the same seeds
                best[name] = min(best[name], seconds_per_frame(partner, observations, args.frames))
        print(json.dumps({
            "benchmark": "batched_partners", "spec": spec, "num_envs": n, "frames": args.frames,
            "batched_kind": type(kinds["batched"]).__name__,
            "ms_per_frame": {name: round(1e3 * s, 4) for name, s in best.items()},
            "speedup": round(best["separate"] / best["batched"], 2), "machine": machine(),
        }))  # fmt: skip


if __name__ == "__main__":
    main()
