"""Many mazes per call: ``vector_env`` (a batched PettingZoo-style parallel env) and its faces."""

from coplay.vector.maze import VectorMazeEnv, vector_env

__all__ = ["VectorMazeEnv", "vector_env"]
