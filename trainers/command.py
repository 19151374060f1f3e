"""``coplay train``: a protocol run from the command line (see ``trainers.runner.ProtocolRun``)."""

from __future__ import annotations

import argparse
import sys
import textwrap
from pathlib import Path
from typing import Any

from coplay.config import PRESETS


def add_parser(commands: Any) -> None:
    from partners import registry
    from trainers.launch import SEAT_CHOICES
    from trainers.protocol import names

    train = commands.add_parser(
        "train",
        help="train SAC in a seat (or both) by one of the paper's protocols",
        description=textwrap.fill(
            f"Run an experiment protocol: {', '.join(names())}, or a TOML file of your own "
            "(start from `coplay train --show-protocol NAME`). Writes DIR/run.pt (resumable), "
            "DIR/agent-SEAT.pt (play it as learned:FILE), DIR/trials.csv, DIR/logs (CSV, TensorBoard) "
            "and DIR/learning_curve.png.",
            width=80,
        ),
        # The partner specs, as `coplay play --help` lists them.
        epilog=registry.__doc__.split("\n\n", 1)[1].replace("for --tilt-x and --tilt-y", "for --partner"),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    train.add_argument("--protocol", help="a protocol's name or a TOML file")
    train.add_argument(
        "--seat", default="tilt_x", choices=SEAT_CHOICES, help="the learner's seat (default %(default)s)"
    )
    train.add_argument(
        "--partner", help="the other seat's partner spec (default: the protocol's, else scripted:expert)"
    )
    train.add_argument("--from", dest="start", metavar="CHECKPOINT", help="start from this agent (agent-SEAT.pt)")
    train.add_argument("--seed", type=int, default=0, help="seed of the whole run (default %(default)s)")
    train.add_argument("--out", help="output folder (default runs/PROTOCOL-SEAT-sSEED)")
    train.add_argument("--resume", metavar="DIR", help="continue the run saved in DIR")
    train.add_argument("--preset", default="paper", choices=sorted(PRESETS), help="maze variant (default %(default)s)")
    train.add_argument("--sac-version", choices=["v1", "v2"], help="SAC with a value network (v1, default) or not")
    train.add_argument("--reward-scale", type=float, help="multiply stored rewards by this (default 1)")
    train.add_argument(
        "--eager", action="store_true", help="do not compile the update (no 15-45 s warm-up, ~6x fewer updates/s)"
    )
    train.add_argument("--show-protocol", metavar="NAME", help="print a protocol's TOML and exit")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from trainers.protocol import load_protocol, protocol_text

    if args.show_protocol:
        print(protocol_text(args.show_protocol)[0], end="")
        return 0
    import logging

    import torch

    from trainers.launch import loggers, new_run
    from trainers.runner import ProtocolRun

    torch.set_num_threads(1)  # networks this small run fastest on one thread
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # not a line per buffer it allocates
    if args.resume:
        clashing = [f"--{k.replace('_', '-')}" for k in ("protocol", "partner", "start", "out") if getattr(args, k)]
        if clashing:
            raise ValueError(f"--resume continues a run as it was set up; drop {clashing}")
        out = Path(args.resume)
        protocol_run = ProtocolRun.resume(out, progress=not args.no_progress, on_rest=None)
        for learner in protocol_run.learners.values():
            learner.set_compile(not args.eager)
    else:
        if not args.protocol:
            raise ValueError("give --protocol NAME (or --resume DIR)")
        protocol = load_protocol(args.protocol)
        out = Path(args.out or f"runs/{protocol.name}-{args.seat}-s{args.seed}")
        overrides = {k: v for k, v in (("version", args.sac_version), ("reward_scale", args.reward_scale)) if v}
        protocol_run = new_run(
            protocol, out, seat=args.seat, partner=args.partner, start=args.start, seed=args.seed,
            preset=args.preset, sac=overrides, compile=not args.eager, progress=not args.no_progress,
        )  # fmt: skip
    protocol_run.loggers = loggers(out)
    print(f"coplay train: {protocol_run.protocol.name} -> {out}", file=sys.stderr)
    history = protocol_run.run()
    _report(history, out)
    return 0


def _report(history: list[dict[str, Any]], out: Path) -> None:
    from trainers.curves import block_success, curve_points

    blocks = block_success(history)
    if blocks:
        print("training success per 10-trial block: " + " ".join(f"{b:.0%}" for b in blocks))
    points = curve_points(history)
    for p in points:
        print(
            f"test after {p['frames']} frames: success {p['success_rate']:.0%}, "
            f"score {p['mean_score']:.1f} ± {p['score_sem']:.1f} (n={p['n']})"
        )
    expert = [r for r in history if r["kind"] == "test" and r["agent"] != "learner"]
    if expert:
        mean = sum(r["score"] for r in expert) / len(expert)
        print(f"with {expert[0]['agent']} in the agent's seat: score {mean:.1f} (n={len(expert)})")
    print(f"wrote {out}/run.pt, agent-*.pt, trials.csv, logs/ and learning_curve.png")
