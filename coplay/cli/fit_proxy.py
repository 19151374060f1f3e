"""``coplay fit-proxy``: clone one seat of recorded sessions into a ProxyPartner file."""

from __future__ import annotations

import argparse
from typing import Any

from coplay.cli.arguments import add_seed, check_output_file, count, integer
from coplay.env import SEATS


def add_parser(commands: Any) -> None:
    fit = commands.add_parser("fit-proxy", help="clone one seat of recordings into a ProxyPartner file")
    fit.add_argument("recordings", nargs="+", metavar="DIR", help="recorded session folders")
    fit.add_argument("--seat", required=True, choices=SEATS, help="the seat to clone")
    fit.add_argument("-o", "--output", required=True, metavar="FILE", help="where to save the proxy")
    fit.add_argument("--history", type=integer(1, 200), default=3,
                     help="frames of observations it sees (default %(default)s)")  # fmt: skip
    fit.add_argument("--epochs", type=count, default=60, help="training epochs (default %(default)s)")
    add_seed(fit, help="training seed")
    fit.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from coplay.play import recording
    from partners.proxy import ProxyPartner

    check_output_file(args.output, "-o")
    recordings = [recording.load(folder) for folder in args.recordings]  # every folder checked before the work
    proxy = ProxyPartner.fit(recordings, args.seat, history=args.history, epochs=args.epochs, seed=args.seed)
    path = proxy.save(args.output)
    s = proxy.settings
    error = proxy.action_error(recordings)
    print(
        f"cloned {args.seat} from {s['trials']} trials ({s['frames']} frames), learning its {s['target']}: "
        f"action MSE on them {error:.5f}, residual spread {s['residual_spread']:.4f}"
    )
    print(f"saved {path}; play it with --{args.seat.replace('_', '-')} proxy:{path}")
    return 0
