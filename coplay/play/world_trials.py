"""run_world_trials: blocks of trials played at once, as the worlds of one ``VectorMazeEnv``.

A block is what one ``run_trials(env, partners, trials, seed=seed)`` call
plays, and each block is played as that call plays it, trial for trial:
the same start corners, the same resets with the same seeds, the same
``TrialResult``s (``coplay.play.trials`` states these rules once, for both).
The blocks wait in a queue; each world plays one block at a time, all its
trials in order (a partner may carry state from trial to trial, as a replay
does), and takes the next block from the queue when it is done. A world
left without one is no longer stepped.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from coplay.env import SEATS, check_action
from coplay.play.partner import Partner
from coplay.play.trials import TrialResult, check_partners, learns, reset_partners, trial_reset, trial_result
from coplay.vector.maze import VectorMazeEnv


@dataclass(frozen=True)
class TrialBlock:
    """``trials`` trials of ``partners`` (seat -> partner), seeded with ``seed``: one ``run_trials`` call's trials."""

    partners: Mapping[str, Partner]
    trials: int
    seed: int | None = None


class WorldsActor(Protocol):
    """Acts for some players of all worlds at once (one batched forward for many agents, say)."""

    def acts_for(self, block: int, seat: str) -> bool:
        """Whether this actor acts for ``seat`` in block ``block`` (else that partner's own ``act`` is called)."""
        ...

    def act(self, observations: Mapping[str, np.ndarray], blocks: Sequence[int], actions: np.ndarray) -> None:
        """Write the actions it ``acts_for`` into ``actions`` [N, 2] (columns in ``SEATS`` order).

        Args:
            observations: seat -> [N, 8], every world's observation (an idle world's is stale).
            blocks: per world, the index of the block it plays, -1 for a world with none.
            actions: [N, 2] float64, to write into: row w, column s for ``SEATS[s]`` of world w's block.
        """
        ...


def run_world_trials(
    env: VectorMazeEnv,
    blocks: Sequence[TrialBlock],
    *,
    actor: WorldsActor | None = None,
    on_block: Callable[[int, list[TrialResult]], None] | None = None,
) -> list[list[TrialResult]]:
    """Play every block's trials in the worlds of ``env``, each block as ``run_trials`` plays it, to the bit.

    Up to ``env.num_envs`` blocks play together, in the order of ``blocks``; a world whose block is over
    takes the next one. Each frame ``actor`` (if any) acts for the players it ``acts_for``, in all worlds at
    once, and every other partner acts on its own world's observation (checked as ``MazeEnv.step`` checks
    it). Partners that learn (an ``observe`` of their own) are refused: play them with ``run_trials``.

    Args:
        env: the worlds; made with ``autoreset=False``, so that a finished world waits for its next trial.
        blocks: the blocks, in the order the worlds take them up.
        actor: acts for some players of all worlds at once.
        on_block: called with a block's index and its results as soon as its last trial is over.

    Returns:
        Per block, its trials' results: what ``run_trials(maze, block.partners, block.trials, seed=block.seed)``
        returns on a ``MazeEnv`` of that world's config (unseeded, a block starts where the world's turn of
        starts is).

    Raises:
        ValueError: ``env`` resets finished worlds itself, a block has a negative number of trials or
            partners that do not fill the seats (or learn), or a partner's action is unusable.
        TypeError: a partner is not a ``Partner``.

    Examples:
        >>> from coplay.play.world_trials import TrialBlock, run_world_trials
        >>> from coplay.vector import VectorMazeEnv
        >>> from partners import make_partner
        >>> def pair():
        ...     return {seat: make_partner("scripted:expert", seat=seat) for seat in ("tilt_x", "tilt_y")}
        >>> env = VectorMazeEnv(2, autoreset=False)
        >>> done = run_world_trials(env, [TrialBlock(pair(), 2, seed=s) for s in (1, 2, 3)])
        >>> [[result.start_corner for result in block] for block in done]
        [[0, 1], [0, 1], [0, 1]]
        >>> env.close()
    """
    if env.autoreset:
        raise ValueError("run_world_trials needs a VectorMazeEnv with autoreset=False")
    for b, block in enumerate(blocks):
        if isinstance(block.trials, bool) or not isinstance(block.trials, int) or block.trials < 0:
            raise ValueError(f"block {b}: trials must be a whole number >= 0, got {block.trials!r}")
        check_partners(block.partners)
        for seat, partner in block.partners.items():
            if learns(partner):
                raise ValueError(f"block {b}: the partner for {seat} learns from its transitions; use run_trials")
    results: list[list[TrialResult]] = [[] for _ in blocks]
    n = env.num_envs
    pending = deque(range(len(blocks)))
    current = [-1] * n  # per world, the block it plays; -1 once there is none left for it
    trial = [0] * n  # per world, its block's trial now playing
    own = [[actor is None or not actor.acts_for(b, seat) for seat in SEATS] for b in range(len(blocks))]

    def take(w: int) -> None:
        """Give world ``w`` the next block with a trial to play (a block of none is done when it comes up)."""
        current[w], trial[w] = -1, 0
        while pending:
            b = pending.popleft()
            if blocks[b].trials > 0:
                current[w] = b
                return
            if on_block is not None:
                on_block(b, results[b])

    def begin(worlds: list[int]) -> dict[str, np.ndarray]:
        """Reset these worlds for their next trial, and then its partners."""
        starts = [trial_reset(blocks[current[w]].seed, trial[w], len(env.configs[w].starts)) for w in worlds]
        obs = env.reset_worlds(worlds, [seed for seed, _ in starts], [options for _, options in starts])
        for w in worlds:
            reset_partners(blocks[current[w]].partners, blocks[current[w]].seed, trial[w])
        return obs

    for w in range(n):
        take(w)
    first = [w for w in range(n) if current[w] >= 0]
    if not first:
        return results
    obs = begin(first)
    while True:
        playing = [w for w, b in enumerate(current) if b >= 0]
        if not playing:
            return results
        actions = np.zeros((n, len(SEATS)))
        if actor is not None:
            actor.act(obs, current, actions)
        for w in playing:
            b = current[w]
            for s, seat in enumerate(SEATS):
                if own[b][s]:
                    actions[w, s] = check_action(blocks[b].partners[seat].act(obs[seat][w].copy()), seat)[0]
        step = {seat: actions[:, [s]] for s, seat in enumerate(SEATS)}
        obs, _, terminations, truncations, infos = env.step(step, worlds=playing)  # idle worlds stay put
        done = np.flatnonzero(terminations["tilt_x"] | truncations["tilt_x"]).tolist()
        if not done:
            continue
        info = infos["tilt_x"]
        for w in done:
            b = current[w]
            results[b].append(trial_result(trial[w], info, w))
            trial[w] += 1
            if trial[w] == blocks[b].trials:
                if on_block is not None:
                    on_block(b, results[b])
                take(w)
        again = [w for w in done if current[w] >= 0]  # a world with no block left is not reset: it is done
        if again:
            obs = begin(again)
