"""``coplay study-sim``: an online study played by simulated people, into a folder like the online study's own."""

from __future__ import annotations

import argparse
import json
from typing import Any

from coplay.cli.arguments import check_output_folder, integer


def add_parser(commands: Any) -> None:
    sim = commands.add_parser(
        "study-sim",
        help="an online study (STUDY.toml) played by simulated people, assigned and recorded as people would be",
        description="Play every condition of STUDY.toml with simulated participants through the same plans, the "
        "same assignment and the same database as coplay serve's; export the result with coplay study-data.",
    )
    sim.add_argument("study", help="the study file")
    sim.add_argument("--out", required=True, help="a new folder for the study's database and recordings")
    sim.add_argument("--people", "--personas", dest="people", default="adaptive", help="who plays the people: "
                     "adaptive (default), scripted, or partner specs separated by commas, taken in turn")  # fmt: skip
    sim.add_argument("--participants", type=integer(1, 100_000), metavar="N",
                     help="how many (default: as many as the study wants)")  # fmt: skip
    sim.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from coplay.online.simulate import PEOPLE, simulate
    from coplay.online.study_file import Study

    study = Study.load(args.study)
    out = check_output_folder(args.out, "--out")
    people = args.people if args.people in PEOPLE else [spec for spec in args.people.split(",") if spec]
    if not people:
        from coplay.core.errors import ConfigError

        raise ConfigError(f"--people {args.people!r}: give adaptive, scripted or partner specs")
    url = simulate(study, out, people=people, participants=args.participants)
    print(json.dumps({"study": study.name, "out": str(out), "database": url}))
    return 0
