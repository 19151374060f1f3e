"""A participant's path through a study, and where they stand on it, from what the database holds.

The path is the same for everyone in a condition (or, within subjects, an order): screening, consent,
instructions, the practice trials, the conditions' trials with a questionnaire after chosen blocks, the
questionnaires at the end, the debrief, and completion. ``path(study, order)`` lists its steps; ``current(steps,
progress)`` is the first step not done. Nothing else is stored about where a participant is: a participant who
comes back after a reload, another browser or a server that was killed is shown the step the database says is
next, so the database is the one place that knows.

A ``play`` step is one of a participant's game sessions (``part``: ``"practice"`` or a condition's name) up to a
number of trials: a condition with a questionnaire after its first block has two play steps of the same part,
one before the questionnaire and one after it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

from coplay.online.study_file import Study

PRACTICE = "practice"  # the part (game session) of the practice trials
END = "end"  # the occasion of the questionnaires asked at the end
StepKind = Literal["screening", "consent", "instructions", "play", "questionnaire", "debrief", "complete"]
DONE_EVENTS = {"screening": "screened", "consent": "consented", "instructions": "instructed", "debrief": "debriefed"}


@dataclass(frozen=True)
class Step:
    """One step of a participant's path. A ``play`` step is done when its ``part`` has ``until`` trials played
    (practice trials for the practice, otherwise the participant's trials over all their conditions); a
    ``questionnaire`` step when ``questionnaire`` is answered on ``occasion``."""

    kind: StepKind
    part: str | None = None
    until: int = 0
    block: int = 0  # a play step: the block it ends with, from 1
    questionnaire: str | None = None
    occasion: str | None = None

    @property
    def name(self) -> str:
        """A short name for the step, as the dashboard and the events show it."""
        if self.kind == "play":
            return f"{self.part} to trial {self.until}"
        if self.kind == "questionnaire":
            return f"{self.questionnaire} ({self.occasion})"
        return self.kind


@dataclass
class Progress:
    """What the database holds of one participant's way along the path."""

    events: set[str] = field(default_factory=set)  # the kinds of their events
    practice_trials: int = 0  # practice trials played whole
    trials: int = 0  # the participant's trials played whole, over all their conditions
    answered: set[tuple[str, str]] = field(default_factory=set)  # (questionnaire, occasion) submitted whole
    completed: bool = False


def occasion(condition: str, block: int) -> str:
    """The occasion of a questionnaire asked after ``block`` (from 1) of ``condition``."""
    return f"{condition} block {block}"


def path(study: Study, order: Sequence[str]) -> list[Step]:
    """The steps of a participant who plays the conditions ``order`` (their assignment's)."""
    conditions = {c.name: c for c in study.conditions}
    steps = [Step("screening"), Step("consent"), Step("instructions")]
    if study.practice_trials:
        steps.append(Step("play", part=PRACTICE, until=study.practice_trials, block=1))
    played = 0
    for name in order:
        condition = conditions[name]
        for block, trials in enumerate(condition.block_trials, 1):
            played += trials
            due = [q for q in study.questionnaires if block in q.after_blocks]
            if due or block == condition.blocks:
                steps.append(Step("play", part=name, until=played, block=block))
            steps += [Step("questionnaire", questionnaire=q.name, occasion=occasion(name, block)) for q in due]
    steps += [Step("questionnaire", questionnaire=q.name, occasion=END) for q in study.questionnaires if q.at_end]
    return [*steps, Step("debrief"), Step("complete")]


def is_done(step: Step, progress: Progress) -> bool:
    if step.kind == "play":
        return (progress.practice_trials if step.part == PRACTICE else progress.trials) >= step.until
    if step.kind == "questionnaire":
        return (step.questionnaire or "", step.occasion or "") in progress.answered
    if step.kind == "complete":
        return progress.completed
    return DONE_EVENTS[step.kind] in progress.events


def current(steps: Sequence[Step], progress: Progress) -> Step:
    """The first step of ``steps`` not done (the last, ``complete``, once every one is)."""
    return next((step for step in steps if not is_done(step, progress)), steps[-1])


def trials_wanted(study: Study, order: Sequence[str]) -> int:
    """The trials (not counting practice) a participant who plays ``order`` plays in all."""
    conditions = {c.name: c for c in study.conditions}
    return sum(conditions[name].trials for name in order)


def first_trial(study: Study, order: Sequence[str], part: str) -> int:
    """The participant's number of the first trial of ``part`` (0 for the practice, which is counted apart)."""
    if part == PRACTICE:
        return 0
    return trials_wanted(study, order[: list(order).index(part)])
