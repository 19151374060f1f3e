"""Seconds to test-drive one agent over the paper's 1,265,625-state grid, on one core; prints JSON.

The agent is the paper's actor (2 x 32 tanh), freshly initialised unless a
checkpoint is given (a trained one costs the same). Grid construction is timed
apart from the drive. Target: under 5 s per agent.

    python benchmarks/testdrive.py [--agent CHECKPOINT] [--rounds 5]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine, pin_to_one_core  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agent", help="an agent checkpoint (default: a freshly initialised actor)")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    core = pin_to_one_core()
    import logging

    import torch

    logging.getLogger("torchrl").setLevel(logging.WARNING)  # its INFO lines go to stdout, where the JSON goes
    torch.set_num_threads(1)
    from coplay.analysis.testdrive import GRID_SIZE, drive, grid_states
    from partners.learned import LearnedPartner
    from trainers.checkpoint import save_checkpoint
    from trainers.sac import SACTrainer

    with tempfile.TemporaryDirectory() as tmp:
        path = args.agent or save_checkpoint(Path(tmp) / "agent.pt", SACTrainer(), full=False)
        agent = LearnedPartner(path)
    start = time.perf_counter()
    states = grid_states()
    grid_s = time.perf_counter() - start
    seconds = []
    for _ in range(args.rounds):
        start = time.perf_counter()
        drive(agent, states)
        seconds.append(time.perf_counter() - start)
    median = statistics.median(seconds)
    print(
        json.dumps(
            {
                "benchmark": "testdrive",
                "machine": machine(),
                "threads": 1,
                "pinned_core": core,
                "states": GRID_SIZE,
                "grid_build_s": round(grid_s, 3),
                "seconds_per_agent": [round(s, 3) for s in seconds],
                "median_seconds_per_agent": round(median, 3),
                "states_per_s": round(GRID_SIZE / median),
                "target_seconds_per_agent": 5.0,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
