"""The game's rules: ``MazeEnv`` (the collaborative maze as a PettingZoo parallel env) and its seats."""

from coplay.env.maze import (
    SEATS,
    SPEED_BOUND,
    Advance,
    MazeEnv,
    SeatInfo,
    check_action,
    check_seat,
    other_seat,
    parallel_env,
    seat_info,
    trial_score,
)

__all__ = [
    "SEATS",
    "SPEED_BOUND",
    "Advance",
    "MazeEnv",
    "SeatInfo",
    "check_action",
    "check_seat",
    "other_seat",
    "parallel_env",
    "seat_info",
    "trial_score",
]
