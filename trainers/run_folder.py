"""``RunFolder``: the folder of a training run, and the one place that knows its files.

A run's folder holds, each file written atomically (``coplay.core.files.write_atomic``):

- ``run.pt``: everything to resume the run (``RunState``: learners, buffers, optimisers, protocol position, trial
  history, torch's RNG), ``trainers.checkpoint.write_torch_file``;
- ``agent-<seat>.pt``: each learner, an agent file (``learned:FILE`` plays it, ``--from FILE`` trains on from it);
- ``partner-<seat>.json``: a partner that learns (an adaptive persona) as the run left them
  (``adaptive:NAME:from=FILE``);
- ``trials.csv``: one row per trial; ``learner.csv``: the learners' probes (``trainers.diagnostics``), once there
  are any;
- ``run.json``: what was run, readable without torch (the report's captions), written last;
- ``learning_curve.png`` and ``learner.png``: the figures, when the run ends.

``trainers.runner.ProtocolRun`` writes its folder through a ``RunFolder`` after every step (or trial), and
``ProtocolRun.resume`` reads it back through one.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from coplay.core.config import MazeConfig, config_from_dict, config_to_dict
from coplay.core.errors import FileError, OutputExistsError
from coplay.core.files import read_text, write_atomic
from coplay.core.version import __version__, stack_versions
from coplay.env import SEATS
from trainers.checkpoint import (
    CheckpointError,
    check_checkpoint,
    check_format,
    checkpoint_dict,
    read_torch_file,
    save_checkpoint,
    trainer_from_dict,
    write_torch_file,
)
from trainers.protocol import Protocol, parse_protocol, parse_toml

if TYPE_CHECKING:
    from trainers.sac import SACTrainer

RUN_FORMAT = "coplay-run"
RUN_VERSION = 1
RUN_FILE = "run.pt"
ABOUT_FILE = "run.json"
TRIALS_FILE = "trials.csv"
LEARNER_FILE = "learner.csv"
# What resuming reads from a run checkpoint.
RUN_KEYS = ("protocol_text", "protocol_source", "seed", "maze_config", "learners", "partners", "position",
            "trials_played", "history", "torch_rng")  # fmt: skip
# What a run's run.json tells (the report reads them).
ABOUT_KEYS = ("protocol", "protocol_source", "seed", "seats", "steps_done", "steps", "coplay_version")


@dataclass
class RunState:
    """A run as ``run.pt`` keeps it: everything needed to go on where it stopped.

    Args:
        protocol: the run's protocol (read back from its TOML text).
        seed: the run's seed.
        maze: the maze config its trials are played on.
        learners: each learning seat's ``SACTrainer``.
        partners: each other seat's partner spec (``partners.make_partner``), None for a partner not made from one
            (a live person), in seat order.
        torch_rng: torch's global RNG state (``torch.get_rng_state()``).
        partner_states: what each partner that learns (an adaptive persona) has learnt, by seat.
        position: the steps of the schedule completed.
        trials_played: the training trials played so far (each one's number picks its seeds).
        step_trials: the trials played of the step in progress (a checkpoint inside a step).
        step_frames: the frames played of the step in progress.
        history: one row per trial (``trials.csv``).
        diagnostics: one row per probe of a learner (``learner.csv``).
        watches: each learner's ``trainers.diagnostics.CollapseWatch`` state, by seat.
    """

    protocol: Protocol
    seed: int
    maze: MazeConfig
    learners: dict[str, SACTrainer]
    partners: dict[str, str | None]
    torch_rng: Any
    partner_states: dict[str, dict[str, Any]] = field(default_factory=dict)
    position: int = 0
    trials_played: int = 0
    step_trials: int = 0
    step_frames: int = 0
    history: list[dict[str, Any]] = field(default_factory=list)
    diagnostics: list[dict[str, Any]] = field(default_factory=list)
    watches: dict[str, dict[str, Any]] = field(default_factory=dict)


class RunFolder:
    """The folder ``path`` of a training run: writes a ``RunState`` into it and reads one back.

    Args:
        path: the run's folder (made on the first ``write``).

    Examples:
        >>> import tempfile
        >>> folder = RunFolder(tempfile.mkdtemp())
        >>> folder.holds_run, folder.finished()
        (False, False)
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    @classmethod
    def new(cls, path: str | Path) -> RunFolder:
        """The folder for a new run, refused if it holds one.

        Args:
            path: the run's folder.

        Returns:
            The ``RunFolder`` at ``path``.

        Raises:
            OutputExistsError: ``path`` holds a run already (continue it with ``ProtocolRun.resume``).
        """
        folder = cls(path)
        if folder.holds_run:
            raise OutputExistsError(f"{folder.run_file} exists: resume it (--resume) or choose another --out")
        return folder

    def __repr__(self) -> str:
        return f"RunFolder({str(self.path)!r})"

    @property
    def run_file(self) -> Path:
        """``run.pt``, the checkpoint that resumes the run."""
        return self.path / RUN_FILE

    @property
    def holds_run(self) -> bool:
        """Whether the folder holds a run's checkpoint (``run.pt``)."""
        return self.run_file.exists()

    # -- writing ------------------------------------------------------------------------------------
    def write(self, state: RunState, *, names: Mapping[str, str] | None = None) -> None:
        """Write every file of the run: the agents, the partners that learnt, ``run.pt``, the tables, ``run.json``.

        Each file is written atomically, and ``run.json`` last: a run whose ``run.json`` says it is finished has
        every other file of its last step.

        Args:
            state: the run as it stands.
            names: the name of each partner that learnt, for its ``partner-<seat>.json`` (default: the seat).
        """
        import pandas as pd

        self.path.mkdir(parents=True, exist_ok=True)
        for seat, learner in state.learners.items():
            save_checkpoint(self.path / f"agent-{seat}.pt", learner, extra={"protocol": state.protocol.name})
        names = names or {}
        for seat, learnt in state.partner_states.items():  # adaptive:NAME:from=partner-SEAT.json
            person = {"name": names.get(seat, seat), "spec": state.partners.get(seat), "learnt": learnt}
            write_atomic(self.path / f"partner-{seat}.json", json.dumps(person, indent=1))
        write_torch_file(
            self.run_file,
            {
                "format": RUN_FORMAT,
                "version": RUN_VERSION,
                "coplay_version": __version__,
                "protocol_text": state.protocol.text,
                "protocol_source": state.protocol.source,
                "seed": state.seed,
                "maze_config": config_to_dict(state.maze),
                "learners": {seat: checkpoint_dict(learner) for seat, learner in state.learners.items()},
                "partners": state.partners,
                # What a partner that learns (an adaptive persona) has learnt, so a resumed run meets the same person.
                "partner_states": state.partner_states,
                "position": state.position,
                "trials_played": state.trials_played,
                "step_trials": state.step_trials,
                "step_frames": state.step_frames,
                "history": state.history,
                "diagnostics": state.diagnostics,
                "watches": state.watches,
                "torch_rng": state.torch_rng,
            },
        )
        write_atomic(self.path / TRIALS_FILE, pd.DataFrame(state.history).to_csv(index=False))
        if state.diagnostics:
            write_atomic(self.path / LEARNER_FILE, pd.DataFrame(state.diagnostics).to_csv(index=False))
        about = {
            "protocol": state.protocol.name,
            "protocol_source": state.protocol.source,
            "seed": state.seed,
            "seats": {s: "learner" if s in state.learners else state.partners.get(s) for s in SEATS},
            "sac": {s: learner.config.to_dict() for s, learner in state.learners.items()},
            "steps_done": state.position,
            "steps": len(state.protocol.schedule()),
            "warnings": {seat: watch["warnings"] for seat, watch in state.watches.items() if watch.get("warnings")},
            "coplay_version": __version__,
            "versions": stack_versions(),
        }
        write_atomic(self.path / ABOUT_FILE, json.dumps(about, indent=1))

    def write_figures(self, history: list[dict[str, Any]], diagnostics: list[dict[str, Any]], *, title: str) -> None:
        """Draw ``learning_curve.png`` from ``history`` and, given any ``diagnostics``, ``learner.png``.

        Args:
            history: the run's trial rows.
            diagnostics: the run's probe rows.
            title: the figures' title.
        """
        from trainers.curves import plot_diagnostics, plot_learning_curve

        plot_learning_curve(history, self.path / "learning_curve.png", title=title)
        if diagnostics:
            plot_diagnostics(diagnostics, self.path / "learner.png", title=title)

    # -- reading ------------------------------------------------------------------------------------
    def read(self) -> RunState:
        """The run that ``run.pt`` holds, its learners rebuilt (``trainers.checkpoint.trainer_from_dict``).

        Returns:
            The ``RunState`` the last ``write`` wrote.

        Raises:
            CheckpointError: ``run.pt`` is missing, unreadable, of another format or version, lacks what resuming
                needs, or holds a protocol or maze config that cannot be read back.
        """
        path = self.run_file
        data = read_torch_file(path, "run checkpoint")
        check_format(data, path, RUN_FORMAT, RUN_VERSION, kind="training run", what="run")
        lacking = [key for key in RUN_KEYS if key not in data]
        if lacking:
            raise CheckpointError(f"{path}: the run checkpoint lacks {lacking}")
        if not data.get("protocol_text"):
            raise CheckpointError(f"{path}: the run's protocol was not read from TOML, so it cannot be resumed")
        source = str(data["protocol_source"])
        protocol = parse_protocol(parse_toml(data["protocol_text"], source), source, data["protocol_text"])
        try:
            maze = config_from_dict(data["maze_config"])
        except (TypeError, ValueError) as error:
            raise CheckpointError(f"{path}: the run's maze config is invalid: {error}") from None
        learners = {}
        for seat, saved in data["learners"].items():
            learners[seat], _ = trainer_from_dict(check_checkpoint(saved, f"{path} [{seat}]"), f"{path} [{seat}]")
        return RunState(
            protocol=protocol,
            seed=int(data["seed"]),
            maze=maze,
            learners=learners,
            partners=dict(data["partners"]),
            partner_states=dict(data.get("partner_states", {})),
            position=int(data["position"]),
            trials_played=int(data["trials_played"]),
            step_trials=int(data.get("step_trials", 0)),
            step_frames=int(data.get("step_frames", 0)),
            history=list(data["history"]),
            diagnostics=list(data.get("diagnostics", [])),  # runs from before the diagnostics have none
            watches=dict(data.get("watches", {})),
            torch_rng=data["torch_rng"],
        )

    def about(self) -> dict[str, Any]:
        """What ``run.json`` tells of the run: its protocol, seed, seats, SAC configs, steps done and warnings.

        Returns:
            ``run.json``'s contents.

        Raises:
            FileError: ``run.json`` is missing, not JSON, or lacks what a run's ``run.json`` tells.
        """
        path = self.path / ABOUT_FILE
        data = read_text(path, "run summary", json.loads, corrupt=(json.JSONDecodeError,), problem="not valid JSON")
        missing = [key for key in ABOUT_KEYS if key not in data] if isinstance(data, dict) else list(ABOUT_KEYS)
        if missing:
            raise FileError(f"{path}: not a coplay run summary (it lacks {missing})")
        return data

    def finished(self) -> bool:
        """Whether the folder holds a run that has done every step of its protocol (by its ``run.json``).

        Returns:
            False without a ``run.json``.

        Raises:
            FileError: ``run.json`` is there but not a run's (``about``).
        """
        if not (self.path / ABOUT_FILE).exists():
            return False
        about = self.about()
        return bool(about["steps_done"] == about["steps"])
