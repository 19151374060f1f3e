"""coplay: the collaborative maze of "Real-World Human-Robot Collaborative RL", as software."""

import coplay.core.gl  # noqa: F401  (must run before mujoco is imported)
from coplay.core.config import PRESETS, MazeConfig, TrayLimits, preset
from coplay.core.version import __version__
from coplay.env import SEATS, MazeEnv, parallel_env
from coplay.play.single_seat import SingleSeatEnv
from coplay.tasks import TASKS, make_env
from coplay.vector import VectorMazeEnv, vector_env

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
