"""``coplay tasks``: the benchmark's named, versioned tasks and what each changes from the paper's game."""

from __future__ import annotations

import argparse
from typing import Any


def add_parser(commands: Any) -> None:
    tasks = commands.add_parser(
        "tasks", help="list the benchmark's tasks (coplay.make_env(ID)) and what each changes from the paper's game"
    )
    tasks.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from coplay.tasks import TASKS

    width = max(len(task_id) for task_id in TASKS)
    preset_of = {task.name.removeprefix("maze-"): task.id for task in TASKS.values()}  # the latest version wins
    for task_id, task in TASKS.items():
        changes = ", ".join(f"{key} = {value!r}" for key, value in task.changes.items()) or "nothing (the paper's)"
        print(f"{task_id:<{width}}  {task.description}")
        print(f"{'':<{width}}  changes: {changes}")
        if preset_of.get(task.name.removeprefix("maze-")) == task_id:
            print(f"{'':<{width}}  --preset {task.name.removeprefix('maze-')} (its latest version)")
    return 0
