"""Seconds to test-drive 8 agents over the 1,265,625-state grid: in one batched pass vs one after another; JSON.

The agents are the paper's actor (2 x 32 tanh), freshly initialised from 8
seeds (a trained one costs the same). Both ways run in this one process on
one core, one torch thread, round after round in turn (best of the rounds:
the machine is shared, so the fastest round is the least disturbed one).
The batched pass is a ``LearnedPopulation`` (``drive_all``); one after
another is ``drive`` per agent, as the test-drive ran before. The actions of
the two are compared too. Target: the batched pass in at most 1 s.

    python benchmarks/testdrive_population.py [--agents 8] [--rounds 5]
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
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    core = pin_to_one_core()
    import logging

    import numpy as np
    import torch

    logging.getLogger("torchrl").setLevel(logging.WARNING)  # its INFO lines go to stdout, where the JSON goes
    torch.set_num_threads(1)
    from coplay.analysis.testdrive import GRID_SIZE, drive, drive_all, grid_states
    from partners.learned import LearnedPartner
    from trainers.checkpoint import save_checkpoint
    from trainers.sac import SACTrainer

    with tempfile.TemporaryDirectory() as tmp:
        agents = {}
        for k in range(args.agents):
            torch.manual_seed(k)
            agents[f"agent{k}"] = LearnedPartner(save_checkpoint(Path(tmp) / f"a{k}.pt", SACTrainer(), full=False))
    states = grid_states()
    batched, one_by_one = [], []
    for _ in range(args.rounds):
        start = time.perf_counter()
        together = drive_all(agents, states)
        batched.append(time.perf_counter() - start)
        start = time.perf_counter()
        alone = {name: drive(agent, states) for name, agent in agents.items()}
        one_by_one.append(time.perf_counter() - start)
    difference = max(float(np.abs(together[n] - alone[n]).max()) for n in agents)
    identical = all(np.array_equal(together[n], alone[n]) for n in agents)
    print(
        json.dumps(
            {
                "benchmark": "testdrive_population",
                "machine": machine(),
                "threads": 1,
                "pinned_core": core,
                "agents": args.agents,
                "states": GRID_SIZE,
                "batched_s": [round(s, 3) for s in batched],
                "one_by_one_s": [round(s, 3) for s in one_by_one],
                "best_batched_s": round(min(batched), 3),
                "best_one_by_one_s": round(min(one_by_one), 3),
                "speedup_of_bests": round(min(one_by_one) / min(batched), 2),
                "max_abs_difference": difference,
                "bit_identical": identical,
                "target_batched_s": 1.0,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
