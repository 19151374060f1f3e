"""The ``coplay`` command: one module per subcommand, each with ``add_parser(commands)`` and ``run(args)``.

``main`` parses the command line, runs the subcommand and turns a
``CoplayError`` (an error coplay raised on purpose, naming what was wrong)
into one line on stderr and exit status 2; anything else is a bug and keeps
its traceback. Building the parser imports nothing heavy: each subcommand
imports torch, pandas or the partners inside its ``run``, so ``coplay --help``
is quick.
"""

from __future__ import annotations

import logging
import os
import sys

from coplay.cli import (
    bots,
    crossplay,
    curves,
    evaluate,
    fit_proxy,
    fit_sim,
    lab,
    play,
    report,
    serve,
    study,
    study_data,
    study_sim,
    tasks,
    testdrive,
    train,
)
from coplay.cli.arguments import Parser
from coplay.core.errors import CoplayError

__all__ = ["SUBCOMMANDS", "build_parser", "main"]

# In the order `coplay --help` lists them.
SUBCOMMANDS = (
    play,
    tasks,
    evaluate,
    fit_proxy,
    fit_sim,
    testdrive,
    crossplay,
    report,
    curves,
    study,
    lab,
    serve,
    bots,
    study_sim,
    study_data,
    train,
)


def build_parser() -> Parser:
    parser = Parser(prog="coplay", description="The collaborative maze: play, train and analyse.")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in SUBCOMMANDS:
        module.add_parser(commands)
    return parser


def quiet_torchrl() -> None:
    """No INFO line from TorchRL per replay buffer it allocates: its logger at WARNING, now and when imported.

    TorchRL sets its logger's level from ``RL_LOGGING_LEVEL`` when it is imported (a user's setting is kept);
    worker processes inherit the variable.
    """
    if os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING") == "WARNING":
        logging.getLogger("torchrl").setLevel(logging.WARNING)  # in case it is imported already


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    quiet_torchrl()
    try:
        return int(args.run(args))
    except CoplayError as error:
        command = " ".join(filter(None, (args.command, getattr(args, "lab_command", None))))
        print(f"coplay {command}: {error}", file=sys.stderr)
        return 2
