"""coplay: the collaborative maze of "Real-World Human-Robot Collaborative RL", as software."""

import coplay.core.gl  # noqa: F401  (must run before mujoco is imported)
from coplay.core.config import PRESETS, MazeConfig, TrayLimits, preset
from coplay.core.version import __version__
from coplay.env import SEATS, MazeEnv, parallel_env
from coplay.play.single_seat import SingleSeatEnv
from coplay.tasks import TASKS, make_env
from coplay.vector import VectorMazeEnv, vector_env


def _register_with_gymnasium() -> None:
    """``gymnasium.make("coplay/<task id>", partner=...)`` for every task (``partners.gymnasium_envs``)."""
    import gymnasium

    for task_id in TASKS:
        gymnasium.register(
            id=f"coplay/{task_id}",
            entry_point="partners.gymnasium_envs:single_seat_env",
            vector_entry_point="partners.gymnasium_envs:seat_vector_env",
            kwargs={"task": task_id},
            max_episode_steps=None,  # the env ends a trial itself, at the task's max_frames
        )


_register_with_gymnasium()

__all__ = [
    "PRESETS",
    "SEATS",
    "MazeConfig",
    "MazeEnv",
    "SingleSeatEnv",
    "TASKS",
    "TrayLimits",
    "VectorMazeEnv",
    "__version__",
    "make_env",
    "parallel_env",
    "preset",
    "vector_env",
]
