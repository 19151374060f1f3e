"""The benchmark's tasks: named, versioned mazes whose numbers mean the same thing next year.

A task is a frozen set of ``MazeConfig`` fields that differ from the paper's
game, under a name and a version (``maze-paper-v1``). Changing a registered
task's numbers makes a new version, never a new meaning for an old id: the
tests pin every version's whole config (tests/data/tasks_v1.json).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from coplay.core.config import MAZES, MazeConfig
from coplay.core.errors import ConfigError
from coplay.env import MazeEnv


@dataclass(frozen=True)
class Task:
    """One maze of the benchmark: ``changes`` are the ``MazeConfig`` fields that differ from the paper's."""

    name: str
    version: int
    description: str
    changes: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "changes", MappingProxyType(dict(self.changes)))
        self.config  # noqa: B018  (a task whose fields MazeConfig refuses is refused when registered)

    @property
    def id(self) -> str:
        return f"{self.name}-v{self.version}"

    @property
    def config(self) -> MazeConfig:
        return MazeConfig().replace(**self.changes)

    @property
    def module(self) -> str:
        """The PettingZoo-style module of this task: ``coplay.tasks.maze_paper_v1``."""
        return "coplay.tasks." + self.id.replace("-", "_")

    def make_env(self, **kwargs: Any) -> MazeEnv:
        """The task's PettingZoo parallel env; ``kwargs`` go to ``MazeEnv`` (``render_mode``, ``render_size``)."""
        for clashing in ("config", "preset", "backend"):
            if clashing in kwargs:
                raise ConfigError(f"task {self.id} brings its own maze: do not also give {clashing}=")
        return MazeEnv(config=self.config, **kwargs)


_TASKS = tuple(Task(name, version, description, changes) for name, version, description, changes in MAZES)

TASKS: Mapping[str, Task] = MappingProxyType({task.id: task for task in _TASKS})


def get_task(task_id: str) -> Task:
    """The task of that id; ``ConfigError`` naming the known ids otherwise."""
    try:
        return TASKS[task_id]
    except KeyError:
        hint = ""
        latest = [t.id for t in TASKS.values() if t.name == task_id]
        if latest:
            hint = f" (tasks have versions: {', '.join(latest)})"
        raise ConfigError(f"unknown task {task_id!r}{hint}; known: {', '.join(TASKS)}") from None


def make_env(task_id: str, **kwargs: Any) -> MazeEnv:
    """The two-seat env of a registered task: ``coplay.make_env("maze-paper-v1", render_mode="rgb_array")``.

    Args:
        task_id: a task of ``coplay.TASKS``, with its version (``"maze-paper-v1"``).
        **kwargs: ``MazeEnv``'s keywords but its maze (``render_mode``, ``render_size``): the task is the maze.

    Returns:
        A ``MazeEnv``, a PettingZoo ``ParallelEnv`` with the seats ``"tilt_x"`` and ``"tilt_y"``.

    Raises:
        ConfigError: an unknown task (the message lists the known ones), or a keyword that would change its maze.

    Examples:
        >>> import numpy as np, coplay
        >>> env = coplay.make_env("maze-paper-v1")
        >>> observations, infos = env.reset(seed=0)
        >>> sorted(observations), observations["tilt_x"].shape
        (['tilt_x', 'tilt_y'], (8,))
        >>> actions = {seat: np.zeros(1, np.float32) for seat in env.agents}
        >>> observations, rewards, terminations, truncations, infos = env.step(actions)
        >>> rewards
        {'tilt_x': -1.0, 'tilt_y': -1.0}
    """
    return get_task(task_id).make_env(**kwargs)
