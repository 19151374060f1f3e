"""An online study played by simulated people: the same study file, assignment, plans and database as the browser's.

``simulate(study, out, people=...)`` brings in as many simulated participants as the study wants. Each arrives
through ``StudyDatabase.arrive`` (so it is assigned exactly as a person would be, in the order of arrival), plays
the practice trials and then each of its conditions' plans through ``coplay.live.LiveSession``, the shell a browser
session and a lab session play, on the simulated tray at full speed, and its trials go into the database as a
person's would. A simulated person is a partner spec in the person's seat: ``adaptive:P1`` to ``adaptive:P7``
(people who learn with practice and adapt to their partner) or ``scripted:P1`` to ``scripted:P7``, taken in turn.

The folder it leaves is an online study's: ``OUT/study.sqlite`` and ``OUT/<participant>/<condition>/`` (each
session's ``live.json``, ``trials.csv`` and recording), so ``coplay study-data`` exports it as it exports people.
Simulated participants answer no questionnaire.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from coplay.core.config import preset
from coplay.core.errors import OutputExistsError
from coplay.env import MazeEnv
from coplay.live import LivePlan, LiveSession
from coplay.online.database import DATABASE_FILE, StudyDatabase
from coplay.online.study_file import Condition, Study
from coplay.play.partner import Partner

PEOPLE = {"adaptive": [f"adaptive:P{k}" for k in range(1, 8)], "scripted": [f"scripted:P{k}" for k in range(1, 8)]}


def simulate(study: Study, out: str | Path, *, people: str | Sequence[str] = "adaptive",
             participants: int | None = None, progress: Callable[[str], None] | None = None) -> str:  # fmt: skip
    """Play ``study`` with ``participants`` simulated people (default: as many as it wants) into ``out``; the
    database's URL. ``people`` is ``"adaptive"``, ``"scripted"`` or a list of partner specs, taken in turn."""
    from partners.registry import make_partner

    specs = list(PEOPLE[people]) if isinstance(people, str) else list(people)
    if not specs:
        raise ValueError("no simulated people to play the study")
    config = preset(study.preset) if study.max_frames is None else preset(study.preset, max_frames=study.max_frames)
    for spec in specs:  # a bad one refused before anything is written
        make_partner(spec, config, seat=study.conditions[0].seat)
    out = Path(out)
    if (out / DATABASE_FILE).exists():
        raise OutputExistsError(f"{out} already holds a study's data: choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    url = f"sqlite:///{(out / DATABASE_FILE).resolve()}"
    db = StudyDatabase(url, name=study.name, sha256=study.sha256, conditions=[c.name for c in study.conditions],
                       assignment=study.assignment, seed=study.seed,
                       time_limit_minutes=study.time_limit_minutes)  # fmt: skip
    conditions = {c.name: c for c in study.conditions}
    wanted = participants if participants is not None else study.participants_wanted
    say = progress or (lambda line: print(line, file=sys.stderr, flush=True))
    for arrival in range(wanted):
        spec = specs[arrival % len(specs)]
        participant = f"sim-{arrival:04d}"
        row = db.arrive(participant, {"person": spec.replace(":", "_")})
        seat = conditions[row.order[0]].seat
        person = make_partner(spec, config, seat=seat)  # one person through practice and every condition
        seed = study.seed * 100_003 + arrival
        if study.practice_trials:
            practice = LivePlan(participant=participant, humans={seat: spec}, partner=study.practice_partner,
                                trials=study.practice_trials, seed=seed, extra={"kind": "practice"})  # fmt: skip
            history = _play(practice, MazeEnv(config), {seat: person}, out / participant / "practice")
            for number, trial in enumerate(history):
                db.store_trial(participant, condition="practice", kind="practice", number=number,
                               recording=f"{participant}/practice/recording", recording_trial=number,
                               score=trial["score"], success=bool(trial["success"]), complete=True)  # fmt: skip
        number = 0
        for name in row.order:
            condition = conditions[name]
            plan = _plan(condition, participant, spec, seed)
            folder = out / participant / name
            history = _play(plan, MazeEnv(config), {condition.seat: person}, folder)
            for index, trial in enumerate(t for t in history if t["kind"] in ("train", "play")):
                db.store_trial(participant, condition=name, kind="play", number=number,
                               recording=f"{participant}/{name}/recording", recording_trial=index,
                               score=trial["score"], success=bool(trial["success"]), complete=True)  # fmt: skip
                number += 1
        code = db.complete(participant, trials_wanted=number)
        say(f"coplay study-sim: {participant} ({spec}) played {' > '.join(row.order)}: {number} trials, code {code}")
    return url


def _plan(condition: Condition, participant: str, spec: str, seed: int) -> LivePlan:
    return LivePlan(participant=participant, humans={condition.seat: spec}, partner=condition.partner,
                    protocol=condition.protocol, agent=None if condition.agent is None else str(condition.agent),
                    trials=condition.trials, seed=seed, extra={"condition": condition.name})  # fmt: skip


def _play(plan: LivePlan, env: MazeEnv, humans: dict[str, Partner], folder: Path) -> list[dict[str, Any]]:
    return LiveSession(plan, env, humans, folder).run(resume=False)
