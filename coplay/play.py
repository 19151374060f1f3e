"""run_trials: any two partners, one in each seat, for a number of trials."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass

import numpy as np

from coplay.env import SEATS, MazeEnv
from partners.base import Partner


@dataclass(frozen=True)
class TrialResult:
    """How one trial went: score as the paper counts it (200 minus frames used; 0 without the goal)."""

    trial: int
    score: int
    success: bool
    frames: int
    start_corner: int | None


def partner_seed(seed: int | None, trial: int, seat: str) -> int | None:
    """A distinct, reproducible seed for each partner in each trial."""
    if seed is None:
        return None
    return int(np.random.SeedSequence([seed, trial, SEATS.index(seat)]).generate_state(1)[0])


def run_trials(
    env: MazeEnv,
    partners: Mapping[str, Partner],
    n_trials: int,
    *,
    seed: int | None = None,
    on_step: Callable[[MazeEnv, int], None] | None = None,
) -> list[TrialResult]:
    """Play ``n_trials`` trials with ``partners[seat]`` in each seat; see ``iter_trials``."""
    return list(iter_trials(env, partners, n_trials, seed=seed, on_step=on_step))


def iter_trials(
    env: MazeEnv,
    partners: Mapping[str, Partner],
    n_trials: int,
    *,
    seed: int | None = None,
    on_step: Callable[[MazeEnv, int], None] | None = None,
) -> Iterator[TrialResult]:
    """Play trials with ``partners[seat]`` in each seat, yielding each result as it ends.

    Every partner is reset at each trial's start and ``observe``s each of its
    transitions. ``on_step(env, trial)`` is called after each reset and step
    (to render, for instance).
    """
    missing = [seat for seat in SEATS if seat not in partners]
    unknown = [seat for seat in partners if seat not in SEATS]
    if missing or unknown:
        raise ValueError(f"partners must fill exactly the seats {list(SEATS)}; missing {missing}, unknown {unknown}")
    if n_trials < 0:
        raise ValueError(f"n_trials must be >= 0, got {n_trials}")
    for trial in range(n_trials):
        obs, infos = env.reset(seed=seed if trial == 0 else None)
        for seat, partner in partners.items():
            partner.reset(seat, seed=partner_seed(seed, trial, seat))
        if on_step:
            on_step(env, trial)
        while env.agents:
            actions = {seat: partners[seat].act(obs[seat]) for seat in SEATS}
            next_obs, rewards, terminations, truncations, infos = env.step(actions)
            for seat, partner in partners.items():
                partner.observe(
                    {
                        "seat": seat,
                        "observation": obs[seat],
                        "action": actions[seat],
                        "reward": rewards[seat],
                        "next_observation": next_obs[seat],
                        "terminated": terminations[seat],
                        "truncated": truncations[seat],
                        "info": infos[seat],
                    }
                )
            obs = next_obs
            if on_step:
                on_step(env, trial)
        info = infos["tilt_x"]
        yield TrialResult(trial, info["score"], info["success"], info["frame"], info["start_corner"])
