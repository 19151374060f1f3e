"""The agent file: a trained seat on disk, as the trainers write it and the learned partner reads it.

One ``torch.save`` file holding only tensors and plain containers, so it
loads with ``weights_only=True`` and no code runs from it. It lives below the
trainers so that playing an agent never imports the code that trained it;
``trainers.checkpoint`` writes it and adds the learner's state for training to
go on.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import math
import pickle
import re
import struct
import warnings
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from coplay.core.config import MazeConfig, config_from_dict
from coplay.core.errors import CoplayError, FileError
from coplay.core.files import read_file
from coplay.core.version import __version__
from coplay.env import check_seat

FORMAT = "coplay-sac"
FORMAT_VERSION = 1
REQUIRED = ("format", "version", "seat", "sac_config", "maze_config", "observation_scales", "actor")


# What torch's weights-only unpickler raises on bytes that are not a torch file of tensors: a truncated or
# corrupt archive, another pickle, a pickle of objects or code (refused, never run). These say why ...
UNREADABLE = (pickle.UnpicklingError, EOFError, RuntimeError, OSError, zipfile.BadZipFile)
# ... and these are the unpickler's own stumbles on garbage, which say nothing about the file.
STUMBLES = (ValueError, LookupError, TypeError, AttributeError, ArithmeticError, struct.error)
# How a torch file starts: a zip archive (torch.save's format) or a pickle (its legacy format).
TORCH_MAGIC = (b"PK\x03\x04", b"\x80")


class CheckpointError(FileError):
    """An agent or checkpoint file that cannot be used: missing, corrupt, foreign, or of another format version."""


@dataclass(frozen=True)
class ActorShape:
    """The policy network's shape, as an agent file's SAC hyperparameters give it (``partners.actor``).

    The defaults are the paper's network, and ``trainers.config.SACConfig``'s: it takes them from here.

    Attributes:
        hidden: units in each hidden layer, > 0; 32 (paper, III-B, and the authors' code).
        layers: hidden layers, tanh, > 0; 2.
        log_std_min: the actor's log standard deviation is clamped to [log_std_min, log_std_max]; -20.
        log_std_max: the clamp's upper end, > log_std_min; 2.
    """

    hidden: int = 32
    layers: int = 2
    log_std_min: float = -20.0
    log_std_max: float = 2.0

    @classmethod
    def of(cls, sac_config: Any) -> ActorShape:
        """The shape in a saved SAC config (a dict); ValueError naming the field that is not usable.

        Args:
            sac_config: an agent file's ``sac_config`` table (``SACConfig.to_dict()``); a field it lacks takes
                the default, and fields other than the shape's are ignored.

        Returns:
            The network's shape.

        Raises:
            ValueError: not a dict, ``hidden`` or ``layers`` not a positive integer, a ``log_std`` bound that is
                not a finite number, or ``log_std_min`` not below ``log_std_max``.
        """
        if not isinstance(sac_config, dict):
            raise ValueError(f"the SAC config is a {type(sac_config).__name__}, not a table")
        values = {f.name: sac_config.get(f.name, f.default) for f in dataclasses.fields(cls)}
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
    """What the learned partner needs from an agent file, checked.

    ``read_agent_file`` builds it; ``check_agent_file`` builds it from contents already loaded.

    Args:
        path: the agent file it was read from.
        seat: the seat the agent was trained for, ``"tilt_x"`` or ``"tilt_y"``.
        shape: the policy network's shape, from the file's SAC hyperparameters.
        observation_scales: the 8 positive divisors the raw observation is scaled by before the network sees it
            (a tensor, as saved).
        actor: the actor's state dict (its weights).
        maze_config: the maze the agent was trained in.
        contents: everything the file holds, for the trainers (the learner's state where a checkpoint has it).
        sha256: the SHA-256 of the file's bytes (hex) when it was read from a file; empty otherwise.
    """

    path: Path
    seat: str
    shape: ActorShape
    observation_scales: Any  # a tensor of 8 divisors
    actor: dict[str, Any]  # the actor's state dict
    maze_config: MazeConfig
    contents: dict[str, Any]  # everything the file holds, for the trainers
    sha256: str = ""  # of the file's bytes, when it was read from a file (``read_agent_file``)


def read_torch_file(
    path: str | Path,
    what: str = "checkpoint",
    *,
    error: type[CoplayError] = CheckpointError,
    problem: str | None = None,
    on_bytes: Callable[[bytes], object] | None = None,
) -> Any:
    """``torch.load`` with ``weights_only``: ``error`` for a missing, empty, truncated, corrupt or foreign file.

    A file of anything but tensors and plain containers is refused, and the message never passes on torch's
    advice to load it with less safety. ``on_bytes`` is given the file's bytes as they were read.

    Args:
        path: the file.
        what: what the file is, for the messages ("checkpoint", "proxy file").
        error: the ``CoplayError`` to raise.
        problem: what a truncated or corrupt file is called in the message (default: "not a readable WHAT
            (truncated, corrupt, or not a coplay file)").
        on_bytes: called with the file's bytes before they are loaded (to hash them, as they were read).

    Returns:
        What ``torch.load`` gives, on the CPU.

    Raises:
        CoplayError: ``error``, for a file that is missing, a folder, unreadable, empty, text, not a torch file,
            truncated or corrupt, or holding a Python object.
    """
    import torch

    problem = problem or f"not a readable {what} (truncated, corrupt, or not a coplay file)"

    def load(data: bytes) -> Any:
        if on_bytes is not None:
            on_bytes(data)
        if not data.startswith(TORCH_MAGIC):
            try:
                data.decode("utf-8")
            except UnicodeDecodeError:
                raise error(f"{path}: not a {what} (not a torch file at all)") from None
            raise error(f"{path}: a text file, not a {what}")
        try:
            with warnings.catch_warnings():  # torch warns about odd pickle protocols before it refuses them
                warnings.simplefilter("ignore")
                return torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
        except STUMBLES:
            raise error(f"{path}: {problem}") from None
        except pickle.UnpicklingError as failure:
            found = re.search(r"GLOBAL (\S+) was not an allowed global", str(failure))
            if found is None:
                raise
            raise error(f"{path}: not a {what}: it holds a Python object ({found.group(1)}); coplay loads tensors, "
                        "never objects or code, from a file") from None  # fmt: skip

    return read_file(path, what, load, corrupt=UNREADABLE, error=error, problem=problem)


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
    """``data`` as an agent file of this format version; CheckpointError naming the file and the problem otherwise.

    Args:
        data: an agent file's contents, as loaded.
        path: the file they came from, for the messages and ``AgentFile.path``.

    Returns:
        The contents, checked (``sha256`` empty: no bytes were read here).

    Raises:
        CheckpointError: another format or format version, a field missing, or an invalid seat, SAC or maze
            configuration, observation scales (not 8 finite positive numbers) or actor (not a state dict).
    """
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
    try:
        scales: np.ndarray = np.asarray(data["observation_scales"], dtype=np.float32)
    except (TypeError, ValueError, RuntimeError):
        scales = np.empty(0, dtype=np.float32)
    if scales.shape != (8,) or not np.isfinite(scales).all() or not (scales > 0).all():
        raise CheckpointError(f"{path}: the checkpoint's observation scales are not 8 positive numbers")
    if not isinstance(data["actor"], dict):
        raise CheckpointError(f"{path}: the checkpoint's actor is a {type(data['actor']).__name__}, not weights")
    return AgentFile(Path(path), seat, shape, data["observation_scales"], data["actor"], maze_config, data)


def read_agent_file(path: str | Path) -> AgentFile:
    """The agent file at ``path``, checked; CheckpointError naming the file and the problem otherwise.

    The file is read once: its SHA-256 (``AgentFile.sha256``) is of the bytes its contents were loaded from.
    It is loaded with ``torch.load(weights_only=True)``: tensors and plain containers, never code.

    Args:
        path: the agent file, as ``coplay train`` writes it (``agent-SEAT.pt``) or a trainer's checkpoint.

    Returns:
        The file's contents, checked, with the SHA-256 of its bytes.

    Raises:
        CheckpointError: a file that cannot be used: missing, a folder, unreadable, empty, not a torch file,
            truncated or corrupt, holding Python objects, of another format or format version, lacking a field,
            or with an invalid seat, SAC or maze configuration, observation scales or actor.
    """
    seen: list[bytes] = []
    data = read_torch_file(path, on_bytes=seen.append)
    return dataclasses.replace(check_agent_file(data, path), sha256=hashlib.sha256(seen[0]).hexdigest())
