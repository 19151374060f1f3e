"""LearnedPartner: a trained SAC agent from its agent file, frozen, acting with its mean action.

It reads the file through ``partners.agent_file`` and never imports the trainers.

Two paths compute the mean action. ``play_actions`` (and ``act``, which plays) runs the network in float64,
weights cast once at load, and rounds to float32 at the end: float matrix products sum in an order that
depends on the batch (MKL's kernel for one row is not its kernel for many), which in float32 changes the
last bit of an action, and the game magnifies that into another trial. In float64 those differences
(~1e-16) vanish in the final rounding to float32 (but at exact rounding ties, about 1e-9 of actions), so an
agent plays the same whether it acts alone or in a batch (``LearnedPopulation.actions_of``, cross-play in
worlds). ``actions`` stays in float32 for the test-drive's speed: its 1.27M states go into correlations,
which need no bit equality.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import torch

from coplay.play.partner import PartnerBase, PartnerDescription, check_observation
from partners.actor import make_actor
from partners.agent_file import CheckpointError, read_agent_file


class LearnedPartner(PartnerBase):
    """The agent saved at ``path`` (by ``coplay train``), for the seat it learned; it does not learn on.

    Args:
        path: the agent file (``agent-SEAT.pt``, from ``coplay train``) or a trainer's checkpoint of the same
            format; the partner fills the seat it was trained for.

    Raises:
        CheckpointError: a file that cannot be used (see ``read_agent_file``), or an actor whose weights do not
            fit the network its SAC hyperparameters describe.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        agent = read_agent_file(self.path)
        self.seat = agent.seat
        self.shape = agent.shape
        self.scales = np.asarray(agent.observation_scales, dtype=np.float32)  # checked by read_agent_file
        self.actor = make_actor(self.shape)
        try:
            self.actor.load_state_dict(agent.actor)
        except RuntimeError as error:
            raise CheckpointError(f"{self.path}: the actor's weights do not fit its networks: {error}") from None
        self.name = f"learned:{self.path.name}"
        self._head = self.actor.module[0].module  # the GaussianHead: tanh(loc) is the mean action
        self._sha256 = agent.sha256
        # The play path's network and scales, in float64 (cast once, here).
        self._play_head = copy.deepcopy(self._head).double()
        self._play_scales = self.scales.astype(np.float64)

    def reset(self, seat: str, *, seed: int | None = None) -> None:
        """Start a trial in ``seat`` (the agent is deterministic: ``seed`` is not used).

        Raises:
            ValueError: a seat other than the one the agent was trained for.
        """
        if seat != self.seat:
            raise ValueError(f"{self.path} is an agent for the {self.seat} seat; it cannot fill {seat!r}")

    @torch.no_grad()
    def actions(self, observations: np.ndarray) -> np.ndarray:
        """Mean actions [n, 1] for raw observations [n, 8] in float32: the test-drive's (fast) path.

        Args:
            observations: [n, 8] raw observations, as the env gives them (the agent's scales are applied here).

        Returns:
            [n, 1] float32 mean actions tanh(loc), in [-1, 1]; row i may differ from ``act`` on row i in the
                last bit (see the module's docstring).
        """
        obs = torch.as_tensor(np.asarray(observations, dtype=np.float32) / self.scales)
        loc, _ = self._head(obs)
        return torch.tanh(loc).numpy()

    @torch.no_grad()
    def play_actions(self, observations: np.ndarray) -> np.ndarray:
        """Mean actions [n, 1] (float32) for raw observations [n, 8], computed in float64: the play path, whose
        row i is the same whatever the batch around it (see the module's docstring).

        Args:
            observations: [n, 8] raw observations, as the env gives them.

        Returns:
            [n, 1] float32 mean actions tanh(loc), in [-1, 1]; row i is ``act`` of observation i.
        """
        obs = np.asarray(observations, dtype=np.float32).astype(np.float64) / self._play_scales
        loc, _ = self._play_head(torch.from_numpy(obs))
        return torch.tanh(loc).to(torch.float32).numpy()

    def act(self, observation: np.ndarray) -> np.ndarray:
        """The mean action [1] (float32, in [-1, 1]) for one raw observation [8], on the play path.

        Raises:
            ValueError: an observation that is not 8 finite numbers.
        """
        return self.play_actions(check_observation(observation, self.name)[None])[0]

    def describe(self) -> PartnerDescription:
        return {"kind": "learned", "name": self.name, "seat": self.seat, "path": str(self.path), "sha256": self._sha256}
