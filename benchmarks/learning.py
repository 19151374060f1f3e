"""Does the learner learn? A protocol per (partner, seed), then a final test of the agent; prints JSON.

Each run is ``coplay train`` in-process (its output folder keeps the run,
agent, trial table and learning curve), followed by ``--final-trials`` test
trials of the frozen agent (mean action) next to the same partner on seeds no
training or test trial used. ``--seat both`` trains both seats from scratch,
each learner the other's partner. Runs go in parallel over ``--jobs``
processes, one thread each.

    python benchmarks/learning.py --protocol pilot --partners scripted:expert scripted:intermediate \\
        --seeds 0 1 2 --reward-scale 0.1 --compile --jobs 2 --out runs/learning
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine  # noqa: E402

FINAL_SEED_OFFSET = 1_000_003  # far from the run's own seeds


def one_run(protocol: str, seat: str, partner: str | None, seed: int, out: str, sac: dict, final_trials: int) -> dict:
    import logging

    import torch

    from coplay.env import SEATS, MazeEnv
    from coplay.play import Summary, run_trials
    from partners.learned import LearnedPartner
    from partners.registry import make_partner
    from trainers.config import SACConfig
    from trainers.curves import curve_points
    from trainers.protocol import load_protocol
    from trainers.runner import ProtocolRun
    from trainers.sac import SACTrainer

    torch.set_num_threads(1)
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # its INFO lines go to stdout, where the JSON goes
    torch.manual_seed(seed)
    proto = load_protocol(protocol)
    env = MazeEnv()
    learners = list(SEATS) if seat == "both" else [seat]
    seats, specs = {}, {}
    for s in SEATS:
        if s in learners:
            config = SACConfig.from_dict({**proto.sac, **sac, "buffer_size": proto.buffer_size})
            seats[s] = SACTrainer(config, seat=s, maze=env.config, name=f"sac-{s}")
        else:
            specs[s] = partner or proto.partner or "scripted:expert"
            seats[s] = make_partner(specs[s], env.config, seat=s)
    start = time.perf_counter()
    history = ProtocolRun(proto, seats, env=env, seed=seed, out=out, partner_specs=specs, progress=False).run()
    train_s = time.perf_counter() - start
    final = {s: LearnedPartner(Path(out) / f"agent-{s}.pt") for s in learners}
    players = {s: final.get(s) or make_partner(specs[s], env.config, seat=s) for s in SEATS}
    summary = Summary.of(run_trials(env, players, final_trials, seed=FINAL_SEED_OFFSET + seed))
    return {
        "protocol": proto.name,
        "seat": seat,
        "partner": partner if seat != "both" else "learner",
        "seed": seed,
        "sac": sac,
        "train_seconds": round(train_s, 1),
        "updates": seats[learners[0]].learner.updates,
        "frames": seats[learners[0]].frames_seen,
        "curve": [
            {k: (round(v, 3) if isinstance(v, float) else v) for k, v in p.items()} for p in curve_points(history)
        ],
        "final_test": {
            "trials": summary.trials,
            "success_rate": summary.success_rate,
            "mean_score": round(summary.mean_score, 2),
            "score_sem": round(summary.score_sem, 2),
        },
        "out": out,
    }


def _plot(runs: list[dict], path: Path) -> None:
    import pandas as pd

    from trainers.curves import plot_runs

    histories = {
        f"{r['partner']} seed {r['seed']}": pd.read_csv(Path(r["out"]) / "trials.csv").to_dict("records") for r in runs
    }
    plot_runs(histories, path, title=f"{runs[0]['protocol']}: test score of the tilt_x learner")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--protocol", default="pilot")
    parser.add_argument("--seat", default="tilt_x", choices=["tilt_x", "tilt_y", "both"])
    parser.add_argument("--partners", nargs="+", default=["scripted:expert", "scripted:intermediate"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--reward-scale", type=float, default=1.0)
    parser.add_argument("--compile", action="store_true")
    parser.add_argument("--final-trials", type=int, default=100)
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--out", default="runs/learning")
    args = parser.parse_args()
    sac = {"reward_scale": args.reward_scale, "compile": args.compile}
    partners = [None] if args.seat == "both" else args.partners
    jobs = []
    for partner in partners:
        for seed in args.seeds:
            tag = (partner or "both").replace(":", "-")
            jobs.append(
                (args.protocol, args.seat, partner, seed, f"{args.out}/{Path(args.protocol).stem}-{tag}-s{seed}")
            )
    start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = [pool.submit(one_run, *job, sac, args.final_trials) for job in jobs]
        runs = [f.result() for f in futures]
    _plot(runs, Path(args.out) / "curves.png")
    print(
        json.dumps(
            {"machine": machine(), "wall_seconds": round(time.perf_counter() - start, 1), "runs": runs}, indent=1
        )
    )


if __name__ == "__main__":
    main()
