"""The lab governor's cost per control frame, against the simulation's governor in the same process.

``Governor.cut`` (both axes, a 2 s history of commands at 5 Hz, a measurement up to 150 ms old) against two
calls of ``coplay.physics.limits.safe_rate`` (the simulated tray's, exact for its lag), in alternating timed rounds.
The lab pays the cut between reading mocap and sending the command, inside a 200 ms frame. Prints one JSON
object.

    python benchmarks/governor_cut.py [--cuts 300] [--rounds 5]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine, pin_to_one_core  # noqa: E402

from coplay.core.config import TrayLimits  # noqa: E402
from coplay.hardware.governor import Governor  # noqa: E402
from coplay.physics.limits import safe_rate  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cuts", type=int, default=300)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    core = pin_to_one_core()
    limits = TrayLimits()
    governor, now = Governor(limits, command_delay=0.01, horizon=2.0), 0.0
    for k in range(10):  # the commands of the last 2 s, sign flips on theta
        now += 0.2
        governor.record(now, (0.5 * (-1) ** k, 0.3))
    now += 0.2
    taken = (now - 0.15, now - 0.01)
    lab, sim = [], []
    for _ in range(args.rounds):
        t = time.perf_counter()
        for _ in range(args.cuts):
            governor.cut((1.0, -1.0), (0.05, -0.02), taken, now, 0.3)
        lab.append((time.perf_counter() - t) / args.cuts)
        t = time.perf_counter()
        for _ in range(args.cuts):
            safe_rate(0.05, 0.5, 1.0, 0.3, limits), safe_rate(-0.02, 0.3, -1.0, 0.3, limits)
        sim.append((time.perf_counter() - t) / args.cuts)
    lab_ms, sim_ms = 1e3 * statistics.median(lab), 1e3 * statistics.median(sim)
    print(json.dumps({
        "benchmark": "governor_cut", "core": core, "machine": machine(),
        "lab_ms_per_frame": round(lab_ms, 4), "sim_ms_per_frame": round(sim_ms, 5),
        "lab_over_sim": round(lab_ms / sim_ms, 1), "frame_ms": 200.0,
        "lab_share_of_frame": round(lab_ms / 200.0, 4),
    }))  # fmt: skip


if __name__ == "__main__":
    main()
