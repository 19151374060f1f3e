"""The difficulty ladder: how well each suite member plays next to ``scripted:expert``, the rule that ranks them.

No learned agent enters the rule, so the ladder is a property of the partners
alone: the same for every agent evaluated against them.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from coplay.benchmark.suite import Member, Suite
from coplay.env import other_seat
from coplay.play import run_trials
from coplay.tasks import get_task
from partners.scripted import ScriptedHuman

LADDER_TASK = "maze-paper-v1"


def expert_results(suite: Suite, member: Member, trials: int | None = None) -> tuple[float, float]:
    """``member``'s success rate and mean score next to scripted:expert, on the suite's seed.

    Args:
        suite: the suite, for its seed and default trials.
        member: the member, in its seat of ``LADDER_TASK`` (``maze-paper-v1``), the expert in the other.
        trials: the trials to play (default, or 0: the suite's ``default_trials``).

    Returns:
        ``(success_rate, mean_score)``: the share of trials that reached the goal, in [0, 1], and the mean score.
    """
    env = get_task(LADDER_TASK).make_env()
    partners = {
        member.seat: member.make(env.config),
        other_seat(member.seat): ScriptedHuman("expert", config=env.config),
    }
    results = run_trials(env, partners, trials or suite.default_trials, seed=suite.seed)
    return float(np.mean([r.success for r in results])), float(np.mean([r.score for r in results]))


def rank(measured: Iterable[tuple[str, float, float]]) -> dict[str, int]:
    """Rungs by name: the most successful next to the expert first, ties broken by the higher score, then name.

    Args:
        measured: ``(name, success_rate, mean_score)`` for each member, as ``expert_results`` measures them.

    Returns:
        Each name's rung, 0 (the easiest) to n - 1.
    """
    order = sorted(measured, key=lambda item: (-item[1], -item[2], item[0]))
    return {name: rung for rung, (name, _, _) in enumerate(order)}
