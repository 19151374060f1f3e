"""What each part of a participant's study plays: the ``LivePlan`` of their practice and of each condition.

One function for every player of a study, so that a browser's participant, a simulated one (``coplay study-sim``)
and a bot play the same plans: the same partner, protocol, trials and seed for the same arrival.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from coplay.live import LivePlan
from coplay.online.participant_path import PRACTICE
from coplay.online.study_file import Study


def part_seed(study: Study, arrival: int) -> int:
    """The seed of every part of the participant who arrived ``arrival``-th (from 0)."""
    return study.seed * 100_003 + arrival


def part_seat(study: Study, order: Sequence[str], part: str) -> str:
    """The person's seat in ``part``: the condition's, and for the practice the first condition's."""
    conditions = {c.name: c for c in study.conditions}
    return conditions[order[0] if part == PRACTICE else part].seat


def part_plan(study: Study, *, participant: str, arrival: int, order: Sequence[str], part: str, person: str,
              extra: dict[str, object] | None = None) -> LivePlan:  # fmt: skip
    """The plan of ``part`` (``"practice"`` or one of ``order``) for ``participant``; ``person`` is the spec the
    recording keeps for whoever fills the person's seat (``browser-human:ID``, or a simulated person's)."""
    seat = part_seat(study, order, part)
    seed = part_seed(study, arrival)
    extra = {"study": study.name, "part": part, **(extra or {})}
    if part == PRACTICE:
        return LivePlan(participant=participant, humans={seat: person}, partner=study.practice_partner,
                        trials=study.practice_trials, seed=seed, extra=extra)  # fmt: skip
    if part not in order:
        raise ValueError(f"{participant} does not play {part!r}: their conditions are {list(order)}")
    condition = next(c for c in study.conditions if c.name == part)
    return LivePlan(participant=participant, humans={seat: person}, partner=condition.partner,
                    protocol=condition.protocol, agent=None if condition.agent is None else str(condition.agent),
                    trials=condition.trials, seed=seed, extra=extra)  # fmt: skip


def other_player(entry: dict[str, Any], seat: str | None) -> str:
    """Who played ``seat`` (the one that is not the person's) in a recorded trial's ``entry``, as ``kind:name``: a
    protocol's test may put another player there than the partner of its other trials."""
    player = (entry.get("seats") or {}).get(seat or "") or {}
    return f"{player.get('kind', '')}:{player.get('name', '')}" if player else ""
