"""Cross-play (SPEC, "The experiments", item 5): every agent with every partner, in a random order per partner.

Each partner (a persona, a replay, a proxy, another agent) plays ``trials``
trials with each agent in the agent's seat. As in the paper, the order of the
agents is shuffled for each partner, from a seed that is recorded, so the
same seed gives the same orders and the same games.

With ``own`` (partner -> the name of their own agent) a partner plays the
paper's test: their own agent first, every agent that is nobody's own in
the shuffled order, and their own agent again last. Other partners' own
agents are not played with them.

``crossplay`` plays the blocks one after another on one ``MazeEnv``;
``crossplay_vector`` plays the same trials, with the same rows, as the worlds
of one ``coplay.vector.VectorMazeEnv`` (``coplay.play.world_trials``: each
world plays one block's trials in order, by ``run_trials``' rules), the
learned players of all worlds acting in one ``LearnedPopulation`` forward per
frame (one per seat and network shape), every other player on its own world.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from coplay.core.config import MazeConfig
from coplay.core.errors import ConfigError
from coplay.core.seeding import derive_seed
from coplay.env import SEATS, MazeEnv, other_seat
from coplay.play import Summary, TrialBlock, TrialResult, run_trials, run_world_trials
from coplay.play.trials import learns

ORDERS = ("random", "given")
MAX_WORLDS = 256  # worlds of one vector env in crossplay_vector; more blocks wait for a world to come free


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
    seats = [seat, other_seat(seat)] if swap else [seat]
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
        other = other_seat(block.seat)
        players = {block.seat: agents[block.agent](block.seat), other: partners[block.partner](other)}
        results = run_trials(env, players, trials, seed=block.seed)
        rows.extend(_rows(block, results))
        if on_block is not None:
            on_block(block, Summary.of(results))
    return rows


def _rows(block: Block, results: Sequence[TrialResult]) -> list[dict[str, Any]]:
    return [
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
        for r in results
    ]


def crossplay_vector(
    agents: Mapping[str, Callable[[str], Any]],
    partners: Mapping[str, Callable[[str], Any]],
    *,
    trials: int,
    seat: str = "tilt_x",
    seed: int = 0,
    order: str = "random",
    swap: bool = False,
    config: MazeConfig | None = None,
    own: Mapping[str, str] | None = None,
    on_block: Callable[[Block, Summary], None] | None = None,
    worlds: int = MAX_WORLDS,
    threads: int | None = None,
    population: bool = True,
) -> list[dict[str, Any]]:
    """``crossplay``'s rows (the same trials, in the same order) with the blocks played at once, in simulation.

    Up to ``worlds`` blocks play together, each in a world of one ``VectorMazeEnv`` (``threads`` step them);
    a world whose block is over takes the next, and a world left without one is no longer stepped. Learned
    players (``LearnedPartner``) of one seat and network shape act together in one ``LearnedPopulation``
    forward per frame (``actions_of``); with ``population=False`` each acts alone (its ``act``, as
    ``run_trials`` calls it). A block with a player that learns as it plays (one with an ``observe``) is played
    by ``run_trials`` on a ``MazeEnv`` instead.

    Every trial is the sequential one, start and partners' seeds alike, and it plays out the same to the bit,
    with the population too: a learned agent plays in float64 (``LearnedPartner.play_actions``), where the
    batch's other rounding (a gemm's sums for many rows, not a gemv's for one) vanishes in the action's
    rounding to float32, but at exact rounding ties (about one action in 1e9).
    """
    from coplay.vector import VectorMazeEnv

    check_trials(trials)
    if isinstance(worlds, bool) or not isinstance(worlds, int) or worlds < 1:
        raise ConfigError(f"worlds must be a whole number > 0, got {worlds!r}")
    config = config or MazeConfig()
    blocks = schedule(list(agents), list(partners), seat=seat, seed=seed, order=order, swap=swap, own=own)
    players = []
    for block in blocks:  # every player built before any trial, as a fresh one for each block
        other = other_seat(block.seat)
        players.append({block.seat: agents[block.agent](block.seat), other: partners[block.partner](other)})
    results: list[list[TrialResult]] = [[] for _ in blocks]
    alone = [b for b, pair in enumerate(players) if any(learns(p) for p in pair.values())]
    together = [b for b in range(len(blocks)) if b not in set(alone)]
    if together:
        n = min(worlds, len(together))
        env = VectorMazeEnv(n, config, threads=threads, autoreset=False)

        def report(i: int, done: list[TrialResult]) -> None:
            if on_block is not None:
                on_block(blocks[together[i]], Summary.of(done))

        try:
            played = run_world_trials(
                env,
                [TrialBlock(players[b], trials, blocks[b].seed) for b in together],
                actor=_Populations([players[b] for b in together]) if population else None,
                on_block=report,
            )
        finally:
            env.close()
        for b, mine in zip(together, played, strict=True):
            results[b] = mine
    if alone:
        maze = MazeEnv(config)
        try:
            for b in alone:
                results[b] = run_trials(maze, players[b], trials, seed=blocks[b].seed)
                if on_block is not None:
                    on_block(blocks[b], Summary.of(results[b]))
        finally:
            maze.close()
    return [row for block, done in zip(blocks, results, strict=True) for row in _rows(block, done)]


class _Populations:
    """The learned players of all blocks, one ``LearnedPopulation`` per seat and network shape: a ``WorldsActor``
    for ``run_world_trials``."""

    def __init__(self, players: Sequence[Mapping[str, Any]]) -> None:
        module = sys.modules.get("partners.learned")  # loaded already if any player is a LearnedPartner
        self.member: dict[tuple[int, str], tuple[int, int]] = {}  # (block, seat) -> (population, member)
        self.populations: list[Any] = []
        self.seats: list[str] = []  # the seat each population plays in
        if module is None:
            return
        from partners.learned_population import LearnedPopulation

        groups: dict[tuple[str, Any], dict[str, Any]] = {}  # (seat, shape) -> {agent file's sha256: its player}
        for pair in players:
            for where, player in pair.items():
                if isinstance(player, module.LearnedPartner):
                    group = groups.setdefault((where, player.shape), {})
                    group.setdefault(player.describe()["sha256"], player)
        index = {}
        for key, group in groups.items():
            index[key] = (len(self.populations), {sha: k for k, sha in enumerate(group)})
            self.populations.append(LearnedPopulation(list(group.values())))
            self.seats.append(key[0])
        for b, pair in enumerate(players):
            for where, player in pair.items():
                if isinstance(player, module.LearnedPartner):
                    p, members = index[(where, player.shape)]
                    self.member[(b, where)] = (p, members[player.describe()["sha256"]])

    def acts_for(self, block: int, seat: str) -> bool:
        return (block, seat) in self.member

    def act(self, observations: Mapping[str, np.ndarray], blocks: Sequence[int], actions: np.ndarray) -> None:
        """Every learned player's action, into ``actions`` [N, 2] (columns in SEATS order): one forward each."""
        rows: list[list[tuple[int, int, int]]] = [[] for _ in self.populations]
        for w, b in enumerate(blocks):
            for s, where in enumerate(SEATS):
                found = self.member.get((b, where)) if b >= 0 else None
                if found is not None:
                    rows[found[0]].append((w, s, found[1]))
        for population, where, mine in zip(self.populations, self.seats, rows, strict=True):
            if mine:
                worlds, seats, members = (np.array(column) for column in zip(*mine, strict=True))
                actions[worlds, seats] = population.actions_of(observations[where][worlds], members)
