"""``coplay crossplay``: every agent with every partner, the agents in a random order per partner."""

from __future__ import annotations

import argparse
from typing import Any

from coplay.analysis.crossplay import ORDERS
from coplay.cli.arguments import add_preset_argument, add_seed, check_output_folder, count, named_specs, partner_help
from coplay.core.errors import ConfigError
from coplay.env import SEATS


def _description() -> str:
    return partner_help().replace("for --tilt-x and --tilt-y", "for --agents and --partners")


def add_parser(commands: Any) -> None:
    cross = commands.add_parser(
        "crossplay",
        help="every agent with every partner, agents in a random order per partner",
        describe=_description,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    cross.add_argument("--seat", default=SEATS[0], choices=SEATS, help="the agents' seat (default %(default)s)")
    cross.add_argument("--agents", nargs="+", required=True, metavar="[NAME=]SPEC", help="players for the seat")
    cross.add_argument("--partners", nargs="+", required=True, metavar="[NAME=]SPEC", help="players for the other")
    cross.add_argument("--trials", type=count, default=10, help="trials per pairing (default %(default)s)")
    cross.add_argument("--order", default="random", choices=ORDERS, help="agent order per partner")
    add_seed(cross, help="seed of the orders and games (default: drawn, and recorded)", default=None)
    cross.add_argument("--swap", action="store_true", help="also play every pairing with the seats swapped")
    cross.add_argument(
        "--own",
        nargs="+",
        metavar="PARTNER=AGENT",
        help="the paper's test: the partner plays their own agent first and last, and the agents nobody owns "
        "in between (names as in --partners and --agents)",
    )
    add_preset_argument(cross)
    cross.add_argument("--out", required=True, metavar="DIR", help="output folder")
    cross.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import random as stdlib_random

    own = dict(item.split("=", 1) for item in args.own or [] if "=" in item)
    if len(own) != len(args.own or []):
        raise ConfigError(f"--own takes PARTNER=AGENT items (their names in --partners and --agents), got {args.own}")
    agents, partners = named_specs(args.agents), named_specs(args.partners)
    check_output_folder(args.out, "--out")
    from coplay.analysis.crossplay_output import run_crossplay

    seed = args.seed if args.seed is not None else stdlib_random.randrange(2**31)
    written = run_crossplay(
        agents, partners, args.out,
        trials=args.trials, seat=args.seat, seed=seed, order=args.order, swap=args.swap, own=own, preset=args.preset,
    )  # fmt: skip
    print(f"cross-play seed {seed}; wrote " + ", ".join(str(p) for p in written.values()))
    return 0
