"""maze-goal-corner-v1 as a PettingZoo-style module.

``from coplay.tasks import maze_goal_corner_v1``, then ``maze_goal_corner_v1.parallel_env()``.
"""

from typing import Any

from coplay.env import MazeEnv
from coplay.tasks.registry import get_task

TASK = get_task("maze-goal-corner-v1")


def parallel_env(**kwargs: Any) -> MazeEnv:
    """The task's parallel env; ``kwargs`` go to ``MazeEnv`` (``render_mode``, ``render_size``)."""
    return TASK.make_env(**kwargs)
