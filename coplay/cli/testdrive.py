"""``coplay testdrive``: every agent's mean action on the paper's grid of states, and their correlations."""

from __future__ import annotations

import argparse
from typing import Any

from coplay.cli.arguments import check_output_folder, named_specs
from coplay.core.errors import ConfigError


def add_parser(commands: Any) -> None:
    drive = commands.add_parser(
        "testdrive",
        help="every agent's mean action on the paper's 1,265,625-state grid, and their correlations",
    )
    drive.add_argument("agents", nargs="+", metavar="[NAME=]CHECKPOINT", help="agent checkpoints (agent-SEAT.pt)")
    drive.add_argument("--out", required=True, metavar="DIR", help="output folder")
    drive.add_argument("--reference", metavar="NAME", help="draw each agent's per-cell correlation with this one")
    drive.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    named = named_specs(args.agents, kind="learned", what="agents", form="NAME=PATH")
    if args.reference is not None and args.reference not in named:
        raise ConfigError(f"--reference {args.reference!r} is not among the agents {list(named)}")
    check_output_folder(args.out, "--out")
    from coplay.analysis.testdrive_output import run_testdrive

    written = run_testdrive({name: spec.removeprefix("learned:") for name, spec in named.items()}, args.out,
                            reference=args.reference)  # fmt: skip
    print("wrote " + ", ".join(str(p) for p in written.values()))
    return 0
