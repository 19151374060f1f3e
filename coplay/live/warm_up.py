"""Warming up: what a live session does first, done once in simulation before anything keeps real time."""

from __future__ import annotations

import tempfile

from coplay.core.config import MazeConfig
from coplay.env import SEATS, MazeEnv, check_seat
from coplay.play import run_trials
from coplay.play.partner import Partner


def warm_up(maze: MazeConfig, *, agent_seat: str | None = None, compile: bool = False) -> None:
    """Play one short recorded trial in simulation, with a learning agent in ``agent_seat`` if one is given.

    A first use (an import, pyarrow's first durable Parquet write, torch's first forward pass and update,
    matplotlib's first import, a compiled update's first call) can hold the interpreter for hundreds of ms. In
    the lab that starves the thread that feeds the robot's watchdog; in ``coplay serve`` it is a late frame in
    every other session. So both applications call this before their first real-time frame.

    Args:
        maze: the maze the session plays (the trial is cut to 20 frames).
        agent_seat: the seat of the session's learning agent, or None for a session without one (then nothing
            here imports torch).
        compile: whether the agent's update is compiled, as the session's will be.

    Raises:
        ValueError: ``agent_seat`` is not a seat.
    """
    from coplay.play.recording import Recorder
    from partners.base import Zero

    players: dict[str, Partner] = {seat: Zero() for seat in SEATS}
    if agent_seat is not None:
        import torchrl.record.loggers.tensorboard  # noqa: F401  (a protocol run's loggers)

        from coplay.core.plotting import pyplot
        from trainers.config import SACConfig
        from trainers.launch import one_thread
        from trainers.sac import SACTrainer

        one_thread()  # as the session's updates will run (a compiled update is built for it)
        pyplot()  # matplotlib: the learning curve a protocol run draws at its end
        agent = SACTrainer(SACConfig.from_dict({"compile": compile}), seat=check_seat(agent_seat), maze=maze)
        agent.updates_per_trial = 2
        players[agent_seat] = agent
    with tempfile.TemporaryDirectory(prefix="coplay-warm-up-") as scratch:
        env = MazeEnv(config=maze.replace(max_frames=20))
        recorder = Recorder(f"{scratch}/recording", config=env.config, partners=players, durable=True)
        run_trials(env, players, 1, seed=0, recorder=recorder)
        if agent_seat is not None:
            from trainers.checkpoint import save_checkpoint

            save_checkpoint(f"{scratch}/agent.pt", agent)
