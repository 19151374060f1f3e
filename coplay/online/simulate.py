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
from coplay.online.part_plans import other_player, part_plan, part_seat
from coplay.online.participant_path import PRACTICE, trials_wanted
from coplay.online.study_file import Study
from coplay.play.partner import Partner
from coplay.play.recording import summaries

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
    wanted = participants if participants is not None else study.participants_wanted
    say = progress or (lambda line: print(line, file=sys.stderr, flush=True))
    for arrival in range(wanted):
        spec = specs[arrival % len(specs)]
        participant = f"sim-{arrival:04d}"
        row = db.arrive(participant, {"person": spec.replace(":", "_")})
        person = make_partner(spec, config, seat=part_seat(study, row.order, row.order[0]))  # one person throughout
        parts = ([PRACTICE] if study.practice_trials else []) + list(row.order)
        number = 0
        for part in parts:
            plan = part_plan(study, participant=participant, arrival=arrival, order=row.order, part=part,
                             person=spec)  # fmt: skip
            seat = part_seat(study, row.order, part)
            _play(plan, MazeEnv(config), {seat: person}, out / participant / part)
            # Stored from the recording, as a browser participant's trials are (its trials are the person's, in order).
            for index, entry in enumerate(summaries(out / participant / part / "recording").trials):
                practice = part == PRACTICE
                db.store_trial(participant, condition=part, kind="practice" if practice else "play",
                               number=index if practice else number, recording=f"{participant}/{part}/recording",
                               recording_trial=entry.index, score=int(entry.entry["score"]),
                               success=bool(entry.entry["success"]), complete=entry.complete,
                               partner=other_player(entry.entry, plan.other_seat))  # fmt: skip
                number += not practice
        code = db.complete(participant, trials_wanted=trials_wanted(study, row.order))
        say(f"coplay study-sim: {participant} ({spec}) played {' > '.join(row.order)}: {number} trials, code {code}")
    return url


def _play(plan: LivePlan, env: MazeEnv, humans: dict[str, Partner], folder: Path) -> list[dict[str, Any]]:
    return LiveSession(plan, env, humans, folder).run(resume=False)
