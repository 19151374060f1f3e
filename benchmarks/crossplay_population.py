"""Seconds of cross-play of K learned agents with scripted personas: sequential vs in worlds vs batched; JSON.

The agents are the paper's actor (2 x 32 tanh), freshly initialised from K
seeds (a trained one costs the same per frame), in tilt_x; the partners are
scripted personas in tilt_y. Three ways play the same schedule, round after
round in turn in this one process on one core, one torch thread (best of the
rounds: the machine is shared, so the fastest round is the least disturbed):
``crossplay`` (the blocks one after another on one ``MazeEnv``),
``crossplay_vector(population=False)`` (the blocks as worlds of one vector
env, each agent acting alone) and ``crossplay_vector(population=True)`` (one
``LearnedPopulation`` forward per frame for all learned agents, what
``run_crossplay`` uses). The rows of all three are compared: they must be
equal, to the bit.

    python benchmarks/crossplay_population.py [--agents 8] [--partners 4] [--trials 3] [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine, pin_to_one_core  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, default=8)
    parser.add_argument("--partners", type=int, default=4)
    parser.add_argument("--trials", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    core = pin_to_one_core()
    import logging

    import torch

    logging.getLogger("torchrl").setLevel(logging.WARNING)  # its INFO lines go to stdout, where the JSON goes
    torch.set_num_threads(1)
    from coplay.analysis.crossplay import crossplay, crossplay_vector
    from partners import make_partner
    from partners.scripted import PERSONAS
    from trainers.checkpoint import save_checkpoint
    from trainers.sac import SACTrainer

    def maker(spec: str):  # noqa: ANN202
        return lambda seat: make_partner(spec, seat=seat)

    with tempfile.TemporaryDirectory() as tmp:
        agents = {}
        for k in range(args.agents):
            torch.manual_seed(k)
            path = save_checkpoint(Path(tmp) / f"a{k}.pt", SACTrainer(seat="tilt_x"), full=False)
            agents[f"agent{k}"] = maker(f"learned:{path}")
        personas = list(PERSONAS)[: args.partners]
        partners = {p: maker(f"scripted:{p}") for p in personas}
        play = {"trials": args.trials, "seed": 1, "seat": "tilt_x"}
        ways = {
            "sequential": lambda: crossplay(agents, partners, **play),
            "worlds": lambda: crossplay_vector(agents, partners, population=False, threads=1, **play),
            "batched": lambda: crossplay_vector(agents, partners, population=True, threads=1, **play),
        }
        seconds: dict[str, list[float]] = {way: [] for way in ways}
        rows: dict[str, list] = {}
        for _ in range(args.rounds):
            for way, run in ways.items():
                start = time.perf_counter()
                rows[way] = run()
                seconds[way].append(time.perf_counter() - start)
    best = {way: min(s) for way, s in seconds.items()}
    print(
        json.dumps(
            {
                "benchmark": "crossplay_population",
                "machine": machine(),
                "threads": 1,
                "pinned_core": core,
                "agents": args.agents,
                "partners": personas,
                "trials_per_block": args.trials,
                "trials": len(rows["sequential"]),
                "frames": sum(r["frames"] for r in rows["sequential"]),
                **{f"{way}_s": [round(s, 3) for s in seconds[way]] for way in ways},
                **{f"best_{way}_s": round(best[way], 3) for way in ways},
                "speedup_batched_over_sequential": round(best["sequential"] / best["batched"], 2),
                "speedup_batched_over_worlds": round(best["worlds"] / best["batched"], 2),
                "rows_equal": rows["batched"] == rows["sequential"] and rows["worlds"] == rows["sequential"],
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
