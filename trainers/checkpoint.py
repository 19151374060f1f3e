"""The versioned checkpoint of a SAC agent: what a trained seat is, on disk.

One ``torch.save`` file holding only tensors and plain containers (so it loads
with ``weights_only=True``: no code runs from a checkpoint): the format and
its version, coplay's version, the seat, the SAC hyperparameters, the maze
config and the observation scales, the actor's weights on their own (what
``partners.LearnedPartner`` needs) and, for training to go on, the learner's
whole state, plus whatever the caller adds (a protocol's position, RNG).
Files are written to a temporary name and renamed, so a crash never leaves a
half-written checkpoint under the real name. The format itself (and what
reading it checks) is ``partners.agent_file``, below the trainers.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from coplay.core.config import config_to_dict
from coplay.core.files import write_atomic
from coplay.core.version import __version__
from partners.agent_file import (
    FORMAT,
    FORMAT_VERSION,
    REQUIRED,
    CheckpointError,
    check_agent_file,
    check_format,
    read_torch_file,
)
from trainers.config import SACConfig

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "REQUIRED",
    "CheckpointError",
    "check_checkpoint",
    "check_format",
    "check_full",
    "checkpoint_dict",
    "load_checkpoint",
    "load_trainer",
    "read_torch_file",
    "save_checkpoint",
    "trainer_from_dict",
    "write_torch_file",
]


def checkpoint_dict(trainer: Any, *, extra: dict[str, Any] | None = None, full: bool = True) -> dict[str, Any]:
    """What a checkpoint of ``trainer`` (a ``trainers.SACTrainer``) holds; ``full`` keeps optimiser and buffer."""
    import torch

    return {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "coplay_version": __version__,
        "seat": trainer.seat,
        "name": trainer.name,
        "sac_config": trainer.config.to_dict(),
        "maze_config": config_to_dict(trainer.maze),
        "observation_scales": torch.as_tensor(trainer.scales),
        "actor": trainer.learner.actor.state_dict(),
        "trainer": trainer.state_dict() if full else None,
        "extra": extra or {},
    }


def save_checkpoint(path: str | Path, trainer: Any, *, extra: dict[str, Any] | None = None, full: bool = True) -> Path:
    """Write ``trainer``'s checkpoint to ``path`` atomically (the file is whole or absent).

    Args:
        path: the file to write (its folder is made).
        trainer: the ``SACTrainer``.
        extra: anything else to keep with it (plain data), returned by ``load_trainer``.
        full: keep the optimisers and the replay buffer, so that training can go on; False keeps the policy only
            (an agent file that ``partners.LearnedPartner`` plays).

    Returns:
        ``path``.
    """
    return write_torch_file(path, checkpoint_dict(trainer, extra=extra, full=full))


def write_torch_file(path: str | Path, data: dict[str, Any]) -> Path:
    """``torch.save`` atomically (``coplay.core.files.write_atomic``): the file is whole or absent."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_atomic(path, lambda file: torch.save(data, file))


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """The checkpoint's contents, checked, its configs parsed (``sac_config``, ``maze_config``).

    Args:
        path: a checkpoint written by ``save_checkpoint`` (``coplay train``'s ``agent-SEAT.pt``).

    Returns:
        The contents: a dict of tensors and plain data (no object or code is ever loaded from a file).

    Raises:
        CheckpointError: a missing, empty, truncated, corrupt or foreign file, or one of another format version.
    """
    return check_checkpoint(read_torch_file(path), path)


def check_checkpoint(data: Any, path: str | Path) -> dict[str, Any]:
    """``data`` if it is a checkpoint of this format version, its configs parsed; CheckpointError otherwise."""
    agent = check_agent_file(data, path)
    try:
        data["sac_config"] = SACConfig.from_dict(data["sac_config"])
        data["maze_config"] = agent.maze_config
    except (TypeError, ValueError, KeyError) as error:
        raise CheckpointError(f"{path}: the checkpoint's configuration is invalid: {error}") from None
    return data


def load_trainer(path: str | Path) -> tuple[Any, dict[str, Any]]:
    """A ``SACTrainer`` restored from a full checkpoint, with the checkpoint's ``extra``.

    Args:
        path: a full checkpoint (``save_checkpoint(..., full=True)``).

    Returns:
        ``(trainer, extra)``: the trainer as it was saved (networks, optimisers, buffer, counts), and ``extra``.

    Raises:
        CheckpointError: what ``load_checkpoint`` refuses, a policy-only checkpoint, or a trainer state that does
            not fit its networks.
    """
    return trainer_from_dict(load_checkpoint(path), path)


def check_full(data: dict[str, Any], path: str | Path) -> None:
    """CheckpointError unless checked checkpoint contents ``data`` hold the trainer (its optimisers and buffer)."""
    if data.get("trainer") is None:
        raise CheckpointError(f"{path}: a policy-only checkpoint; training cannot go on from it")


def trainer_from_dict(data: dict[str, Any], path: str | Path) -> tuple[Any, dict[str, Any]]:
    """The trainer in checked checkpoint contents ``data`` (from ``path``, for messages)."""
    import numpy as np

    from trainers.sac import SACTrainer

    check_full(data, path)
    trainer = SACTrainer(data["sac_config"], seat=data["seat"], maze=data["maze_config"], name=data.get("name", "sac"))
    trainer.scales = np.asarray(data["observation_scales"], dtype=np.float32)
    try:
        trainer.load_state_dict(data["trainer"])
    except (KeyError, RuntimeError, ValueError) as error:
        raise CheckpointError(f"{path}: the checkpoint's trainer state does not fit its networks: {error}") from None
    return trainer, data["extra"]
