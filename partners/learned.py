"""LearnedPartner: a trained SAC agent from its agent file, frozen, acting with its mean action.

It reads the file through ``partners.agent_file`` and never imports the trainers.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import torch

from coplay.partner import PartnerBase, PartnerDescription, check_observation
from partners.actor import make_actor
from partners.agent_file import CheckpointError, read_agent_file


class LearnedPartner(PartnerBase):
    """The agent saved at ``path`` (by ``coplay train``), for the seat it learned; it does not learn on."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        agent = read_agent_file(self.path)
        self.seat = agent.seat
        self.shape = agent.shape
        self.scales = np.asarray(agent.observation_scales, dtype=np.float32)
        if self.scales.shape != (8,) or not np.isfinite(self.scales).all() or not (self.scales > 0).all():
            raise CheckpointError(f"{self.path}: the observation scales are not 8 positive numbers: {self.scales}")
        self.actor = make_actor(self.shape)
        try:
            self.actor.load_state_dict(agent.actor)
        except RuntimeError as error:
            raise CheckpointError(f"{self.path}: the actor's weights do not fit its networks: {error}") from None
        self.name = f"learned:{self.path.name}"
        self._head = self.actor.module[0].module  # the GaussianHead: tanh(loc) is the mean action
        self._sha256 = hashlib.sha256(self.path.read_bytes()).hexdigest()

    def reset(self, seat: str, *, seed: int | None = None) -> None:
        if seat != self.seat:
            raise ValueError(f"{self.path} is an agent for the {self.seat} seat; it cannot fill {seat!r}")

    @torch.no_grad()
    def actions(self, observations: np.ndarray) -> np.ndarray:
        """Mean actions for a batch of raw observations [n, 8] (the test-drive's path)."""
        obs = torch.as_tensor(np.asarray(observations, dtype=np.float32) / self.scales)
        loc, _ = self._head(obs)
        return torch.tanh(loc).numpy()

    def act(self, observation: np.ndarray) -> np.ndarray:
        return self.actions(check_observation(observation, self.name)[None])[0]

    def describe(self) -> PartnerDescription:
        return {"kind": "learned", "name": self.name, "seat": self.seat, "path": str(self.path), "sha256": self._sha256}
