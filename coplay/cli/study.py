"""``coplay study``: the paper's whole study in simulation, from a study config."""

from __future__ import annotations

import argparse
from typing import Any

from coplay.cli.arguments import check_output_folder, integer
from coplay.core.errors import ConfigError


def add_parser(commands: Any) -> None:
    from coplay.analysis.shipped import shipped

    names = ", ".join(shipped())
    study = commands.add_parser(
        "study",
        help="the paper's whole study in simulation: training runs, cross-play, test-drive and the report",
        description=f"Runs a study config: a shipped one ({names}; `paper` is the paper's study, `small` every part "
        "with a few trials each) or a TOML file of your own (start from --show-config paper). Running it again "
        "into the same --out continues an interrupted study. How long each takes: docs/study.md.",
    )
    study.add_argument("--config", metavar="NAME|FILE", help=f"a shipped study ({names}) or a TOML file")
    study.add_argument("--out", metavar="DIR", help="output folder (default runs/study-NAME)")
    study.add_argument("--jobs", type=integer(1, 1024), help="processes for the training runs (default: the config's)")
    study.add_argument(
        "--ray", nargs="?", const="local", metavar="ADDRESS",
        help='run the training runs as Ray tasks (pip install -e ".[ray]"): alone, on a local Ray of --jobs CPUs '
        "started for the study; with ADDRESS (auto, HOST:PORT, ray://HOST:PORT), on that running cluster, whose "
        "nodes must all see --out (a shared file system) and have coplay installed",
    )  # fmt: skip
    study.add_argument("--show-config", metavar="NAME", help="print a shipped study config and exit")
    study.add_argument("--no-progress", action="store_true", help="no progress bars")
    study.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from coplay.analysis.study_config import load_study_config, study_config_text

    if args.show_config:
        print(study_config_text(args.show_config), end="")
        return 0
    if not args.config:
        raise ConfigError("give --config NAME|FILE (or --show-config NAME)")
    out = check_output_folder(args.out, "--out") if args.out else None
    config = load_study_config(args.config)
    from coplay.analysis.study import run_study

    run_study(config, out or f"runs/study-{config.name}", jobs=args.jobs, progress=not args.no_progress, ray=args.ray)
    return 0
