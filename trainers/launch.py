"""Setting up a protocol run from specs: what ``coplay train`` and ``coplay study`` both do.

``new_run`` builds the learners (untrained, or from a checkpoint) and the
partners for a protocol; ``train`` runs one to the end in a folder, resuming
it if the folder holds an unfinished run and leaving it alone if it holds a
finished one, so a long study can be restarted where it stopped.
``new_population`` builds K such runs, seeds ``seed`` to ``seed + K - 1``, for
``trainers.runner.run_lockstep`` to play side by side with one population
learner.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from coplay.core.config import MazeConfig
from coplay.core.errors import ConfigError
from coplay.env import SEATS, MazeEnv
from partners.registry import make_partner
from trainers.checkpoint import check_full, load_checkpoint, trainer_from_dict
from trainers.config import named_config
from trainers.protocol import Protocol
from trainers.run_folder import RunFolder
from trainers.runner import ProtocolRun, RunHooks
from trainers.sac import SACTrainer

SEAT_CHOICES = ("tilt_x", "tilt_y", "both")


def one_thread() -> None:
    """Run torch on one intra-op thread in this process, as every command that trains does.

    The networks are small (two hidden layers of 32 units, the paper's; batches of 128): a second thread does not
    help, and it contends with whatever else runs. On this project's 2-core machines an eager update
    (``SACLearner.update``, measured 2026-12-24) took 15 to 18 ms on one thread or two when the machine was quiet,
    and with the other core busy 13 to 20 ms on one thread against 43 to 80 ms on torch's default two. A lab
    session's real-time process, or a server's other sessions, keep the other core busy.
    """
    torch.set_num_threads(1)


def new_run(
    protocol: Protocol,
    out: str | Path | None,
    *,
    seat: str = "tilt_x",
    partner: str | None = None,
    start: str | Path | None = None,
    seed: int = 0,
    preset: str = "paper",
    sac: Mapping[str, Any] | None = None,
    learner: str | None = None,
    compile: bool = True,
    progress: bool = True,
    bar_position: int | None = None,
    log: bool = False,
    diagnose: bool = True,
) -> ProtocolRun:
    """A ``ProtocolRun`` of ``protocol`` with a learner in ``seat`` (or ``both``) and ``partner`` in the other.

    With ``log`` (and an ``out``) the run writes TorchRL's CSV and TensorBoard logs into ``out/logs``.
    ``progress``, ``bar_position`` and ``diagnose`` are ``ProtocolRun``'s.

    ``start`` is an agent checkpoint to start from (a protocol with ``start =
    "checkpoint"`` needs one). A new learner is the named ``learner``
    (default: the protocol's) with the protocol's [sac] and then ``sac`` over it.
    """
    env = MazeEnv(preset=preset)
    checkpoint = check_start(protocol, seat=seat, start=start, learner=learner, partner=partner, maze=env.config,
                             maze_name=f"--preset {preset}")  # fmt: skip
    learner_seats = list(SEATS) if seat == "both" else [seat]
    torch.manual_seed(seed)  # the networks' initial weights
    seats: dict[str, Any] = {}
    for learner_seat in learner_seats:
        if checkpoint is not None and start is not None:
            trainer, _ = trainer_from_dict(checkpoint, start)  # the file check_start read
            trainer.set_compile(compile)
            # A new run's random numbers follow its own seed, not the stream its start left off at.
            trainer.learner.generator = None
            trainer.learner.use_own_generator()
        else:
            run_settings = {"compile": compile, "buffer_size": protocol.buffer_size}
            config = named_config(learner or protocol.learner, protocol.sac, sac or {}, run_settings)
            trainer = SACTrainer(config, seat=learner_seat, maze=env.config, name=f"sac-{learner_seat}")
            # Its own random numbers (seeded from this seed): the run is then what it would be beside others in a
            # population (trainers.runner.run_lockstep), to float rounding.
            trainer.learner.use_own_generator()
        seats[learner_seat] = trainer
    specs = {}
    for other in SEATS:
        if other not in seats:
            specs[other] = partner or protocol.partner or "scripted:expert"
            seats[other] = make_partner(specs[other], env.config, seat=other)
    hooks = RunHooks(loggers=loggers(Path(out))) if log and out is not None else None
    return ProtocolRun(protocol, seats, env=env, seed=seed, out=out, partner_specs=specs, progress=progress,
                       bar_position=bar_position, hooks=hooks, diagnose=diagnose)  # fmt: skip


def check_start(
    protocol: Protocol,
    *,
    seat: str,
    start: str | Path | None = None,
    learner: str | None = None,
    partner: str | None = None,
    maze: MazeConfig | None = None,
    maze_name: str = "this session's maze",
    given_as: str = "--from",
) -> dict[str, Any] | None:
    """Refuse, before anything starts, a run that ``protocol`` cannot play with this learner and this start.

    What ``coplay train``, ``coplay serve``, a lab session and ``new_run`` all check, in one place: a protocol that
    starts from a trained agent has one; an agent to start from is a full checkpoint (optimisers and buffer), for
    this seat and, given ``maze``, trained on it; one learner only, as it is (no ``learner``); no partner when both
    seats learn. Reads the agent's file once, builds no trainer.

    Args:
        protocol: the protocol to run.
        seat: the learner's seat, or ``"both"``.
        start: the agent file to start from, if any.
        learner: the learner asked for by name (``coplay train --learner``), if any.
        partner: the other seat's partner spec, if any.
        maze: the maze the run plays, checked against the agent's.
        maze_name: how the messages name ``maze`` (``"--preset paper"``).
        given_as: how the messages name ``start`` (``"--from"``, or ``"agent ="``, a session file's key).

    Returns:
        The checked contents of ``start``'s checkpoint (``trainers.checkpoint.trainer_from_dict`` builds the
            trainer from them, without reading the file again), or None without a ``start``.

    Raises:
        ConfigError: what is wrong, named as the user gave it.
        CheckpointError: ``start`` is not a readable, full agent checkpoint.
    """
    if seat not in SEAT_CHOICES:
        raise ConfigError(f"seat must be one of {SEAT_CHOICES}, got {seat!r}")
    if protocol.start == "checkpoint" and not start:
        raise ConfigError(
            f"protocol {protocol.name!r} starts from an agent already trained: give {given_as} CHECKPOINT "
            "(an agent-SEAT.pt, e.g. from `coplay train --protocol pretrain`)"
        )
    if start and seat == "both":
        raise ConfigError(f"{given_as} starts one learner; it cannot be used with --seat both")
    if seat == "both" and partner:
        raise ConfigError("with --seat both both seats learn: there is no --partner")
    if start and learner:
        raise ConfigError(f"{given_as} {start} continues an agent as the learner it is: drop --learner")
    if not start:
        return None
    agent = load_checkpoint(start)
    if agent["seat"] != seat:
        raise ConfigError(f"{given_as} {start} is an agent for {agent['seat']}, not {seat}")
    if maze is not None and agent["maze_config"] != maze:
        raise ConfigError(f"{given_as} {start} was trained on another maze config than {maze_name}")
    check_full(agent, start)
    return agent


def new_population(protocol: Protocol, outs: Sequence[str | Path], *, seed: int = 0, **setup: Any) -> list[ProtocolRun]:
    """``len(outs)`` runs of ``protocol``, run k with seed ``seed + k`` in ``outs[k]``, each as ``new_run`` makes it.

    ``setup`` is ``new_run``'s other keywords, the same for every run; run k's progress bar is line k.
    """
    if not outs:
        raise ConfigError("a population needs at least one run")
    return [new_run(protocol, out, seed=seed + k, bar_position=k, **setup) for k, out in enumerate(outs)]


def loggers(out: Path) -> list[Any]:
    """TorchRL's CSV and TensorBoard loggers, writing into ``out/logs``."""
    from torchrl.record.loggers.csv import CSVLogger
    from torchrl.record.loggers.tensorboard import TensorboardLogger

    return [CSVLogger("csv", log_dir=str(out / "logs")), TensorboardLogger("tensorboard", log_dir=str(out / "logs"))]


def finished(out: str | Path) -> bool:
    """Whether ``out`` holds a run that has done every step of its protocol (``RunFolder.finished``)."""
    return RunFolder(out).finished()


def prepare(
    protocol: Protocol, out: str | Path, *, compile: bool = True, **setup: Any
) -> tuple[ProtocolRun | None, str]:
    """The run in ``out`` ready to play, and how: ``(None, "done")``, ``(run, "resumed")`` or ``(run, "new")``.

    ``setup`` is ``new_run``'s keywords; a resumed run keeps the set-up it was started with.
    """
    out = Path(out)
    if finished(out):
        return None, "done"
    if RunFolder(out).holds_run:
        hooks = RunHooks(loggers=loggers(out))
        run, how = ProtocolRun.resume(out, progress=setup.get("progress", True), hooks=hooks), "resumed"
        for learner in run.learners.values():
            learner.set_compile(compile)
    else:
        run, how = new_run(protocol, out, compile=compile, log=True, **setup), "new"
    return run, how


def train(protocol: Protocol, out: str | Path, *, compile: bool = True, **setup: Any) -> str:
    """Run ``protocol`` to its end in ``out``: ``"done"`` if it already was, ``"resumed"`` or ``"new"``."""
    run, how = prepare(protocol, out, compile=compile, **setup)
    if run is not None:
        run.run()
    return how


def train_together(runs: Sequence[tuple[Protocol, str | Path, dict[str, Any]]], *, compile: bool = True) -> list[str]:
    """Each ``(protocol, out, setup)`` run to its end as ``train`` would, the unfinished ones in lockstep with one
    ``PopulationLearner`` for their updates (``trainers.runner.run_lockstep``); how each went."""
    from trainers.runner import run_lockstep

    prepared = [prepare(protocol, out, compile=compile, **setup) for protocol, out, setup in runs]
    playing = [run for run, _ in prepared if run is not None]
    if playing:
        run_lockstep(playing)
    return [how for _, how in prepared]
