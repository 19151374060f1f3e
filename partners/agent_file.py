"""The agent file: a trained seat on disk, as the trainers write it and the learned partner reads it.

One ``torch.save`` file holding only tensors and plain containers, so it
loads with ``weights_only=True`` and no code runs from it. It lives below the
trainers so that playing an agent never imports the code that trained it;
``trainers.checkpoint`` writes it and adds the learner's state for training to
go on.
"""

from __future__ import annotations

import math
import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from coplay._version import __version__
from coplay.config import MazeConfig
from coplay.env import check_seat
from coplay.recording import config_from_dict

FORMAT = "coplay-sac"
FORMAT_VERSION = 1
REQUIRED = ("format", "version", "seat", "sac_config", "maze_config", "observation_scales", "actor")


class CheckpointError(ValueError):
    """An agent or checkpoint file that cannot be used: missing, corrupt, foreign, or of another format version."""


@dataclass(frozen=True)
class ActorShape:
    """The policy network's shape, as an agent file's SAC hyperparameters give it (``partners.actor``)."""

    hidden: int
    layers: int
    log_std_min: float
    log_std_max: float

    @classmethod
    def of(cls, sac_config: Any) -> ActorShape:
        """The shape in a saved SAC config (a dict); ValueError naming the field that is not usable."""
        if not isinstance(sac_config, dict):
            raise ValueError(f"the SAC config is a {type(sac_config).__name__}, not a table")
        defaults = {"hidden": 32, "layers": 2, "log_std_min": -20.0, "log_std_max": 2.0}
        values = {name: sac_config.get(name, default) for name, default in defaults.items()}
        for name in ("hidden", "layers"):
            if isinstance(values[name], bool) or not isinstance(values[name], int) or values[name] <= 0:
                raise ValueError(f"{name} must be a positive integer, got {values[name]!r}")
        for name in ("log_std_min", "log_std_max"):
            if not isinstance(values[name], (int, float)) or not math.isfinite(values[name]):
                raise ValueError(f"{name} must be a finite number, got {values[name]!r}")
        if not values["log_std_min"] < values["log_std_max"]:
            raise ValueError("log_std_min must be below log_std_max")
        return cls(**values)


@dataclass(frozen=True)
class AgentFile:
    """What the learned partner needs from an agent file, checked."""

    path: Path
    seat: str
    shape: ActorShape
    observation_scales: Any  # a tensor of 8 divisors
    actor: dict[str, Any]  # the actor's state dict
    maze_config: MazeConfig
    contents: dict[str, Any]  # everything the file holds, for the trainers


def read_torch_file(path: str | Path, what: str = "checkpoint") -> Any:
    """``torch.load`` with ``weights_only``; CheckpointError for a missing, truncated or corrupt file."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such {what} file")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, OSError, ValueError) as error:
        raise CheckpointError(f"{path}: not a readable {what} (truncated or corrupt?): {error}") from None


def check_format(data: Any, path: str | Path, fmt: str, version: int, *, kind: str, what: str) -> dict[str, Any]:
    """``data`` if it is a dict of format ``fmt`` at ``version``; CheckpointError naming the file otherwise.

    ``kind`` names the file in "not a coplay <kind>", ``what`` in "<what> format version".
    """
    if not isinstance(data, dict) or data.get("format") != fmt:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise CheckpointError(f"{path}: not a coplay {kind} (format {found!r}, expected {fmt!r})")
    if data.get("version") != version:
        raise CheckpointError(
            f"{path}: {what} format version {data.get('version')!r}, "
            f"this coplay ({__version__}) reads version {version}"
        )
    return data


def check_agent_file(data: Any, path: str | Path) -> AgentFile:
    """``data`` as an agent file of this format version; CheckpointError naming the file and the problem otherwise."""
    check_format(data, path, FORMAT, FORMAT_VERSION, kind="SAC checkpoint", what="checkpoint")
    missing = [key for key in REQUIRED if key not in data]
    if missing:
        raise CheckpointError(f"{path}: the checkpoint lacks {missing}")
    try:
        seat = check_seat(data["seat"])
        shape = ActorShape.of(data["sac_config"])
        maze_config = config_from_dict(data["maze_config"])
    except (TypeError, ValueError, KeyError) as error:
        raise CheckpointError(f"{path}: the checkpoint's configuration is invalid: {error}") from None
    if not isinstance(data["actor"], dict):
        raise CheckpointError(f"{path}: the checkpoint's actor is a {type(data['actor']).__name__}, not weights")
    return AgentFile(Path(path), seat, shape, data["observation_scales"], data["actor"], maze_config, data)


def read_agent_file(path: str | Path) -> AgentFile:
    """The agent file at ``path``, checked; CheckpointError naming the file and the problem otherwise."""
    return check_agent_file(read_torch_file(path), path)
