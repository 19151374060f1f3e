"""Batched partners for ``coplay.vector``: any partner spec in one seat of N worlds, one ``act`` call for all.

A learned agent is one forward of its actor for all N worlds; a scripted persona,
the waypoint baseline and an adaptive person are array operations over the N
worlds (``partners.scripted_batch``, ``partners.adaptive_batch``); any other
partner with state of its own per trial (a replay, a proxy) is N independent
partners built from the spec, stepped in one call.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from coplay.core.config import MazeConfig
from coplay.play.seat_vector import BatchedPartner, PartnerPerWorld
from partners.adaptive import AdaptiveHuman
from partners.adaptive_batch import AdaptiveForAll
from partners.learned import LearnedPartner
from partners.registry import make_partner
from partners.scripted import ScriptedHuman
from partners.scripted_batch import ScriptedForAll, WaypointForAll
from partners.waypoint import WaypointController


class LearnedForAll:
    """One frozen learned agent in every world: its mean actions for all N observations in one forward.

    Args:
        agent: the learned agent; every world plays it on its play path (``LearnedPartner.play_actions``).
    """

    def __init__(self, agent: LearnedPartner) -> None:
        self.agent = agent
        self.name = agent.name

    def reset(self, seat: str, worlds: Sequence[int], seeds: Sequence[int | None]) -> None:
        """Check ``seat`` (the agent has no per-trial state: ``worlds`` and ``seeds`` are not used).

        Raises:
            ValueError: a seat other than the one the agent was trained for.
        """
        self.agent.reset(seat)  # checks the seat; the agent has no per-trial state

    def act(self, observations: np.ndarray) -> np.ndarray:
        """The agent's mean actions [N, 1] (float32, in [-1, 1]) for raw observations [N, 8], one per world.

        Raises:
            ValueError: observations not of shape (N, 8), or not finite.
        """
        obs = np.asarray(observations, dtype=np.float32)
        if obs.ndim != 2 or obs.shape[1] != 8 or not np.isfinite(obs).all():
            raise ValueError(f"{self.name}: observations must be finite, of shape (N, 8), got {obs.shape}")
        return self.agent.play_actions(obs).reshape(-1, 1)  # the play path: each world as the agent alone


def batched_partner(
    spec: str, num_envs: int, *, seat: str = "tilt_y", config: MazeConfig | None = None
) -> BatchedPartner:
    """The partner ``spec`` (as ``make_partner`` reads it) in ``seat`` of ``num_envs`` worlds.

    Args:
        spec: a partner spec, as ``make_partner`` reads it (``scripted:expert``, ``learned:agent.pt``, ...).
        num_envs: the number of worlds, N.
        seat: the seat it fills in every world.
        config: the maze it plays (default ``MazeConfig()``).

    Returns:
        A ``BatchedPartner``: ``LearnedForAll`` for a learned agent (one forward for all N worlds),
            ``ScriptedForAll`` for a persona, ``AdaptiveForAll`` for an adaptive one and ``WaypointForAll`` for
            the waypoint baseline (array operations over the worlds), else a ``PartnerPerWorld`` of N partners
            built from ``spec``, one per world.

    Raises:
        ConfigError: a spec that names no partner, or bad arguments.
        FileError: a file the spec names that cannot be used.
    """
    first = make_partner(spec, config, seat=seat)
    if isinstance(first, LearnedPartner):
        return LearnedForAll(first)
    if type(first) is ScriptedHuman:  # exactly: a subclass may play otherwise
        return ScriptedForAll(first.persona, num_envs, first.config)
    if type(first) is AdaptiveHuman:
        return AdaptiveForAll(first.initial, first.learning, num_envs, first.config, learnt=first.learnt)
    if type(first) is WaypointController:
        return WaypointForAll(num_envs, first.config, first.gains, noise=first.noise, name=first.name)
    return PartnerPerWorld([first, *(make_partner(spec, config, seat=seat) for _ in range(num_envs - 1))])
