"""The benchmark's tasks: named, versioned mazes whose numbers mean the same thing next year.

A task is a frozen set of ``MazeConfig`` fields that differ from the paper's
game, under a name and a version (``maze-paper-v1``). Changing a registered
task's numbers makes a new version, never a new meaning for an old id: the
tests pin every version's whole config (tests/data/tasks_v1.json).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from coplay.core.config import MazeConfig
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


_TASKS = (
    Task("maze-paper", 1, "the paper's game: 9 cm opening, goal near the lower right corner, exact sensing"),
    Task(
        "maze-authors",
        1,
        "the authors' code where it differs: the ball counts within 1 cm of the goal centre at any speed; "
        "the human P-gain is 5",
        {"capture_radius": 0.01, "capture_speed": math.inf, "human_gain": 5.0},
    ),
    Task(
        "maze-latency",
        1,
        "the paper's worst human-to-tray latency: every command acts 0.3 s late",
        {"actuation_delay": 0.3},
    ),  # fmt: skip
    Task(
        "maze-solid-ball",
        1,
        "a solid acrylic ball instead of the hollow one: it rolls about 16% faster",
        {"ball": "solid"},
    ),
    Task(
        "maze-sensor-noise",
        1,
        "the ball as motion capture reports it: 3 mm and 2 cm/s of white noise on its position and velocity, "
        "and 1 frame in 20 lost (the seats see the last reading again)",
        {"sensor_position_noise": 0.003, "sensor_velocity_noise": 0.02, "sensor_dropout": 0.05},
    ),
    Task("maze-narrow", 1, "a 7.5 cm opening for the 6 cm ball, instead of 9 cm", {"inner_opening": 0.075}),
    Task(
        "maze-goal-corner",
        1,
        "the goal moved to the lower left corner of the goal side, beside the wall's far end",
        {"goal_position": (-0.06, -0.19)},
    ),
)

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
