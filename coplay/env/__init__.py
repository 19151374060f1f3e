"""The game's rules: ``MazeEnv`` (the collaborative maze as a PettingZoo parallel env) and its seats."""

from coplay.env.maze import SEATS, SPEED_BOUND, MazeEnv, SeatInfo, check_seat, other_seat, parallel_env, trial_score

__all__ = ["SEATS", "SPEED_BOUND", "MazeEnv", "SeatInfo", "check_seat", "other_seat", "parallel_env", "trial_score"]
