"""``coplay evaluate AGENT --seat SEAT``: any agent against every partner of a held-out suite, with intervals."""

from __future__ import annotations

import argparse
import re
from pathlib import Path
from typing import Any

from coplay.cli.arguments import check_output_folder, count
from coplay.env import SEATS, other_seat

DESCRIPTION = """\
Plays AGENT in --seat with every partner of the suite that fills the other seat, on the task, and writes
--out/evaluation.json, evaluation.csv and evaluation.png: per partner and overall the success rate, the mean
score with its 95% bootstrap interval, and the IQM. --against a baseline's evaluation.json adds the
probability that AGENT scores more than the baseline (docs/evaluation.md).

AGENT is a partner spec (below), or module:callable for a policy of your own: a function from the
observation (8 floats) to an action (an array of shape (1,) in [-1, 1]), a Partner, or a factory returning
one (it may take seat= and config=). The module is importable, or a path to a .py file.
"""


def _description() -> str:
    from coplay.cli.arguments import partner_help

    return DESCRIPTION + "\n" + partner_help().replace("for --tilt-x and --tilt-y", "for AGENT")


def _epilog() -> str:
    from coplay.benchmark.suite import suite_names
    from coplay.tasks import TASKS

    return f"suites: {', '.join(suite_names())}; tasks: {', '.join(TASKS)} (coplay tasks describes them)"


def add_parser(commands: Any) -> None:
    evaluate = commands.add_parser(
        "evaluate",
        help="an agent against every partner of a held-out suite: scores with intervals",
        describe=_description,
        epilog_of=_epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    evaluate.add_argument("agent", metavar="AGENT", help="a partner spec, or module:callable")
    evaluate.add_argument("--seat", required=True, choices=SEATS, help="the agent's seat")
    evaluate.add_argument(
        "--suite",
        default="eval-v1",
        help="the partner suite: a shipped one's name or a suite TOML file (default %(default)s)",
    )
    evaluate.add_argument("--task", default="maze-paper-v1", help="the task (default %(default)s)")
    evaluate.add_argument("--trials", type=count, help="trials per partner (default: the suite's)")
    evaluate.add_argument("--members", nargs="+", metavar="NAME", help="play only these members of the suite")
    evaluate.add_argument("--out", metavar="DIR", help="output folder (default evaluations/AGENT-SEAT)")
    evaluate.add_argument("--against", metavar="JSON", help="a baseline's evaluation.json: adds P(improvement)")
    evaluate.add_argument("--no-progress", action="store_true", help="no progress bar")
    evaluate.set_defaults(run=run)


def default_out(agent: str, seat: str) -> Path:
    """``evaluations/<agent>-<seat>``: the agent's spec made a folder name (a file by its folder and stem)."""
    kind, _, rest = agent.partition(":")
    if kind.endswith(".py") or "/" in kind or "\\" in kind:  # path/to/policies.py:act
        kind = Path(kind).stem
    if "/" in rest or "\\" in rest or rest.endswith((".pt", ".py")):
        path = Path(rest.split(":")[0])
        rest = f"{path.parent.name}-{path.stem}" if path.parent.name else path.stem
    name = re.sub(r"[^A-Za-z0-9_.]+", "-", f"{kind}-{rest}" if rest else kind).strip("-.") or "agent"
    return Path("evaluations") / f"{name[:80]}-{seat}"


def run(args: argparse.Namespace) -> int:
    out = check_output_folder(args.out or default_out(args.agent, args.seat), "--out")
    from coplay.benchmark.evaluate import evaluate
    from coplay.benchmark.evaluation_output import check_baseline, format_table, load_evaluation, write_evaluation
    from coplay.benchmark.suite import load_suite
    from coplay.tasks import get_task

    if args.against is not None:  # a baseline that cannot be compared fails before the first trial
        task, suite = get_task(args.task), load_suite(args.suite)
        partners = args.members or [member.name for member in suite.members(other_seat(args.seat))]
        check_baseline(
            load_evaluation(args.against), args.against, task=(task.id, task.version),
            suite=(suite.name, suite.version), seat=args.seat, partners=partners,
        )  # fmt: skip
    evaluation = evaluate(
        args.agent, args.seat, suite=args.suite, task=args.task, trials=args.trials, members=args.members,
        progress=not args.no_progress,
    )  # fmt: skip
    record, written = write_evaluation(evaluation, out, against=args.against)
    print(format_table(record))
    print("wrote " + ", ".join(str(p) for p in written.values()))
    return 0
