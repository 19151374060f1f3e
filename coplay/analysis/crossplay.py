"""Cross-play (SPEC, "The experiments", item 5): every agent with every partner, in a random order per partner.

Each partner (a persona, a replay, a proxy, another agent) plays ``trials``
trials with each agent in the agent's seat. As in the paper, the order of the
agents is shuffled for each partner, from a seed that is recorded, so the
same seed gives the same orders and the same games.

With ``own`` (partner -> the name of their own agent) a partner plays the
paper's test: their own agent first, every agent that is nobody's own in
the shuffled order, and their own agent again last. Other partners' own
agents are not played with them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from coplay.env import SEATS, MazeEnv
from coplay.errors import ConfigError
from coplay.play import Summary, run_trials
from coplay.seeding import derive_seed

ORDERS = ("random", "given")


@dataclass(frozen=True)
class Block:
    """``trials`` trials of one agent with one partner; ``position`` is its place in that partner's order.

    ``role`` is ``own-first`` or ``own-last`` for a partner's own agent, else ``other``.
    """

    partner: str
    agent: str
    position: int
    seat: str
    seed: int
    role: str = "other"


def check_trials(trials: int) -> None:
    if isinstance(trials, bool) or not isinstance(trials, int) or trials <= 0:
        raise ConfigError(f"trials must be a whole number > 0, got {trials!r}")


def schedule(
    agents: Sequence[str],
    partners: Sequence[str],
    *,
    seat: str,
    seed: int,
    order: str = "random",
    swap: bool = False,
    own: Mapping[str, str] | None = None,
) -> list[Block]:
    """Every (partner, agent) block in the order it is played: partner by partner, agents shuffled for each."""
    if seat not in SEATS:
        raise ConfigError(f"seat must be one of {SEATS}, got {seat!r}")
    if order not in ORDERS:
        raise ConfigError(f"order must be one of {ORDERS}, got {order!r}")
    if not agents or not partners:
        raise ConfigError("cross-play needs at least one agent and one partner")
    own = dict(own or {})
    unknown = sorted(set(own) - set(partners)) + sorted(set(own.values()) - set(agents))
    if unknown:
        raise ConfigError(f"own agents name a partner or agent that is not in the cross-play: {unknown}")
    shared = [a for a in agents if a not in own.values()]
    if not shared:
        raise ConfigError("every agent is somebody's own: there are no others to test with")
    seats = [seat, SEATS[1 - SEATS.index(seat)]] if swap else [seat]
    blocks = []
    for p, partner in enumerate(partners):
        mine = shared if partner in own else list(agents)
        ranks = (
            np.random.default_rng(derive_seed(seed, p)).permutation(len(mine))
            if order == "random"
            else range(len(mine))
        )
        played = [(mine[a], "other") for a in ranks]
        if partner in own:
            played = [(own[partner], "own-first"), *played, (own[partner], "own-last")]
        for position, (agent, role) in enumerate(played):
            for s, agent_seat in enumerate(seats):
                # The first block keeps the seeding of the plain schedule; the own agent's second block differs.
                words = [p, agents.index(agent), s] + ([1] if role == "own-last" else [])
                blocks.append(Block(partner, agent, position, agent_seat, derive_seed(seed, *words), role))
    return blocks


def crossplay(
    agents: Mapping[str, Callable[[str], Any]],
    partners: Mapping[str, Callable[[str], Any]],
    *,
    trials: int,
    seat: str = "tilt_x",
    seed: int = 0,
    order: str = "random",
    swap: bool = False,
    env: MazeEnv | None = None,
    own: Mapping[str, str] | None = None,
    on_block: Callable[[Block, Summary], None] | None = None,
) -> list[dict[str, Any]]:
    """Play the schedule; one row per trial. ``agents`` and ``partners`` map names to ``make(seat) -> Partner``."""
    check_trials(trials)
    env = env or MazeEnv()
    rows = []
    for block in schedule(list(agents), list(partners), seat=seat, seed=seed, order=order, swap=swap, own=own):
        other = SEATS[1 - SEATS.index(block.seat)]
        players = {block.seat: agents[block.agent](block.seat), other: partners[block.partner](other)}
        results = run_trials(env, players, trials, seed=block.seed)
        for r in results:
            rows.append(
                {
                    "partner": block.partner,
                    "agent": block.agent,
                    "agent_seat": block.seat,
                    "position": block.position,
                    "role": block.role,
                    "block_seed": block.seed,
                    "trial": r.trial,
                    "score": r.score,
                    "success": r.success,
                    "frames": r.frames,
                    "start_corner": r.start_corner,
                }
            )
        if on_block is not None:
            on_block(block, Summary.of(results))
    return rows
