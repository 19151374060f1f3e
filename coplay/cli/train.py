"""``coplay train``: a protocol run from the command line (see ``trainers.runner.ProtocolRun``)."""

from __future__ import annotations

import argparse
import sys
import textwrap
from pathlib import Path
from typing import Any

from coplay.cli.arguments import (
    add_preset_argument,
    add_seed,
    check_folder,
    check_output_folder,
    integer,
    number,
    partner_help,
)
from coplay.core.errors import ConfigError
from coplay.env import SEATS

SEAT_CHOICES = (*SEATS, "both")  # as trainers.launch takes them
SAC_VERSIONS = ("v1", "v2")  # trainers.config.VERSIONS, without importing the trainers (and torch) for --help
LEARNER_CHOICES = ("paper", "robust")  # trainers.config.LEARNERS, likewise


def _description() -> str:
    from trainers.protocol import names

    return textwrap.fill(
        f"Run an experiment protocol: {', '.join(names())}, or a TOML file of your own "
        "(start from `coplay train --show-protocol NAME`). Writes DIR/run.pt (resumable), "
        "DIR/agent-SEAT.pt (play it as learned:FILE), DIR/trials.csv, DIR/logs (CSV, TensorBoard) "
        "and DIR/learning_curve.png.",
        width=80,
    )


def _epilog() -> str:
    # The partner specs, as `coplay play --help` lists them.
    return partner_help().replace("for --tilt-x and --tilt-y", "for --partner")


def add_parser(commands: Any) -> None:
    train = commands.add_parser(
        "train",
        help="train SAC in a seat (or both) by one of the paper's protocols",
        describe=_description,
        epilog_of=_epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    train.add_argument("--protocol", help="a protocol's name or a TOML file")
    train.add_argument(
        "--seat", default=SEATS[0], choices=SEAT_CHOICES, help="the learner's seat (default %(default)s)"
    )
    train.add_argument(
        "--partner", help="the other seat's partner spec (default: the protocol's, else scripted:expert)"
    )
    train.add_argument("--from", dest="start", metavar="CHECKPOINT", help="start from this agent (agent-SEAT.pt)")
    add_seed(train, help="seed of the whole run")
    train.add_argument("--out", help="output folder (default runs/PROTOCOL-SEAT-sSEED)")
    train.add_argument("--resume", metavar="DIR", help="continue the run saved in DIR")
    add_preset_argument(train)
    train.add_argument(
        "--learner", choices=LEARNER_CHOICES,
        help="the named learner: paper (the paper's SAC v1, the reproduction's) or robust (SAC v2, 2 x 64 "
        "networks: docs/training.md#the-learners); default: the protocol's, else paper",
    )  # fmt: skip
    train.add_argument("--sac-version", choices=SAC_VERSIONS, help="SAC with a value network (v1, default) or not")
    train.add_argument("--reward-scale", type=number(positive=True, high=1e6),
                       help="multiply stored rewards by this (default 1)")  # fmt: skip
    train.add_argument(
        "--eager", action="store_true", help="do not compile the update (no 15-45 s warm-up, ~6x fewer updates/s)"
    )
    train.add_argument(
        "--population", type=integer(1, 1024), metavar="K",
        help="K runs, seeds SEED..SEED+K-1, side by side, their updates in one batched learner; each run its "
        "own folder (OUT/sSEED, default runs/PROTOCOL-SEAT-sSEED), learning as it would alone (to float rounding)",
    )  # fmt: skip
    train.add_argument("--show-protocol", metavar="NAME", help="print a protocol's TOML and exit")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.set_defaults(run=run)


def _check_start(args: argparse.Namespace, protocol: Any) -> None:
    """What the run would refuse (``trainers.launch.check_start``), before any folder is made."""
    from coplay.core.config import preset
    from trainers.launch import check_start

    check_start(protocol, seat=args.seat, start=args.start, learner=args.learner, partner=args.partner,
                maze=preset(args.preset), maze_name=f"--preset {args.preset}")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from trainers.protocol import load_protocol, protocol_text

    if args.show_protocol:
        print(protocol_text(args.show_protocol)[0], end="")
        return 0
    if args.population is not None:
        return _run_population(args)
    if args.resume:
        clashing = [
            f"--{k.replace('_', '-')}" for k in ("protocol", "partner", "start", "out", "learner") if getattr(args, k)
        ]
        if clashing:
            raise ConfigError(f"--resume continues a run as it was set up; drop {clashing}")
        out = check_folder(args.resume, "--resume", "run folder")
    else:
        if not args.protocol:
            raise ConfigError("give --protocol NAME (or --resume DIR)")
        protocol = load_protocol(args.protocol)
        out = check_output_folder(args.out or f"runs/{protocol.name}-{args.seat}-s{args.seed}", "--out")
        _check_start(args, protocol)
    from trainers.launch import loggers, new_run, one_thread
    from trainers.runner import ProtocolRun, RunHooks

    one_thread()
    if args.resume:
        protocol_run = ProtocolRun.resume(out, progress=not args.no_progress, hooks=RunHooks(loggers=loggers(out)))
        for learner in protocol_run.learners.values():
            learner.set_compile(not args.eager)
    else:
        protocol_run = new_run(
            protocol, out, seat=args.seat, partner=args.partner, start=args.start, seed=args.seed,
            preset=args.preset, sac=_overrides(args), learner=args.learner, compile=not args.eager,
            progress=not args.no_progress, log=True,
        )  # fmt: skip
    print(f"coplay train: {protocol_run.protocol.name} -> {out}", file=sys.stderr)
    history = protocol_run.run()
    _report(history, out)
    return 0


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    return {k: v for k, v in (("version", args.sac_version), ("reward_scale", args.reward_scale)) if v}


def _run_population(args: argparse.Namespace) -> int:
    from trainers.protocol import load_protocol

    if args.resume:
        raise ConfigError(
            "--population starts new runs; each member's folder resumes on its own: coplay train --resume DIR"
        )
    if not args.protocol:
        raise ConfigError("give --protocol NAME")
    protocol = load_protocol(args.protocol)
    _check_start(args, protocol)
    seeds = range(args.seed, args.seed + args.population)
    outs = [
        check_output_folder(f"{args.out}/s{seed}" if args.out else f"runs/{protocol.name}-{args.seat}-s{seed}", "--out")
        for seed in seeds
    ]
    from trainers.launch import new_population, one_thread
    from trainers.runner import run_lockstep

    one_thread()
    runs = new_population(
        protocol, outs, seed=args.seed, seat=args.seat, partner=args.partner, start=args.start,
        preset=args.preset, sac=_overrides(args), learner=args.learner, compile=not args.eager,
        progress=not args.no_progress, log=True,
    )  # fmt: skip
    print(f"coplay train: {protocol.name} x {args.population} (seeds {seeds[0]}..{seeds[-1]}) -> "
          f"{', '.join(map(str, outs))}", file=sys.stderr)  # fmt: skip
    for seed, out, history in zip(seeds, outs, run_lockstep(runs), strict=True):
        print(f"-- seed {seed}: {out}")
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
