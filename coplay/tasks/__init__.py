"""Named, versioned tasks: ``coplay.make_env("maze-paper-v1")``, or PettingZoo's way,
``from coplay.tasks import maze_paper_v1; env = maze_paper_v1.parallel_env()``."""

from coplay.tasks.registry import TASKS, Task, get_task, make_env

__all__ = ["TASKS", "Task", "get_task", "make_env"]
