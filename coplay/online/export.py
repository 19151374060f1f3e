"""An online study's data as tidy tables: ``coplay study-data OUT --export DIR``.

Four tables, each as Parquet and CSV, one row per observation:

- ``participants``: id, arrival, condition and order, state (``completed``, ``excluded``, ``timed_out``, ``left``
  or still active), the reason it ended, its flags (``marked`` by a screening rule), the recruitment platform's
  parameters (one column each, ``recruitment_<NAME>``), when it arrived and ended, and ``flagged``: whether the
  analysis should look twice (excluded, or marked);
- ``trials``: participant, condition, practice or play, the trial's number, its recording and index there, score,
  success, complete;
- ``answers``: participant, questionnaire, occasion, item, value (as JSON text, so that every kind fits a column);
- ``events``: participant, kind, detail (JSON text), time.

Nothing is left out: excluded and departed participants are in every table, flagged. ``datasheet.json`` says what
the tables hold: the study and its file's hash, the versions of the pages participants were shown (from the
``page`` events), coplay's and the stack's versions, counts by condition and state, and exclusions by reason.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Callable, Sequence
from operator import attrgetter
from pathlib import Path
from typing import Any

import pandas as pd
from sqlalchemy import select

from coplay.core.errors import FileError
from coplay.core.files import write_atomic
from coplay.online.database import Answer, Event, Participant, StudyRow, TrialRow, engine_for

TABLES = ("participants", "trials", "answers", "events")
PAGE_EVENTS = {"consented": "consent", "instructed": "instructions", "debriefed": "debrief"}


def export(url: str, folder: str | Path) -> dict[str, Any]:
    """Write the study in the database at ``url`` to ``folder`` (its four tables and ``datasheet.json``); the
    datasheet."""
    studies, people, events, tables = read_tables(url)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for name, table in tables.items():
        table.to_parquet(folder / f"{name}.parquet", index=False)
        table.to_csv(folder / f"{name}.csv", index=False)
    sheet = datasheet(studies, people, events, tables)
    write_atomic(folder / "datasheet.json", json.dumps(sheet, indent=1, default=str))
    return sheet


def read_tables(url: str) -> tuple[list[Any], list[Any], list[Any], dict[str, pd.DataFrame]]:
    """The database at ``url``'s studies, participants and events (its rows) and its four tables."""
    from sqlalchemy.exc import SQLAlchemyError
    from sqlalchemy.orm import Session

    engine = engine_for(url)
    try:
        with Session(engine) as db:
            studies = db.execute(select(StudyRow)).scalars().all()
            people = db.execute(select(Participant).order_by(Participant.study, Participant.arrival)).scalars().all()
            trials = db.execute(select(TrialRow).order_by(TrialRow.id)).scalars().all()
            answers = db.execute(select(Answer).order_by(Answer.id)).scalars().all()
            events = db.execute(select(Event).order_by(Event.id)).scalars().all()
    except SQLAlchemyError as error:
        raise FileError(f"{url}: not an online study's database ({getattr(error, 'orig', None) or error})") from None
    finally:
        engine.dispose()
    if not studies:
        raise FileError(f"{url}: no study in this database")
    parameters = sorted({key for p in people for key in p.recruitment})
    participant_columns: dict[str, Callable[[Any], Any]] = {
        "participant": attrgetter("id"), **_columns("study", "arrival", "condition"),
        "order": lambda p: " > ".join(p.order), **_columns("state", "reason"),
        "flags": lambda p: "; ".join(p.flags), "flagged": lambda p: p.state == "excluded" or bool(p.flags),
        "trials_played": attrgetter("trial"), **_columns("completion_code", "arrived_at", "ended_at"),
        **{f"recruitment_{key}": _recruitment(key) for key in parameters},
    }  # fmt: skip
    tables = {
        "participants": _table(people, participant_columns),
        "trials": _table(
            trials,
            _columns(
                "participant",
                "condition",
                "kind",
                "number",
                "recording",
                "recording_trial",
                "score",
                "success",
                "complete",
                "partner",
                "at",
            ),
        ),  # fmt: skip
        "answers": _table(
            answers,
            {
                **_columns("participant", "questionnaire", "occasion", "item"),
                "value": lambda a: json.dumps(a.value["value"]),
                "at": attrgetter("at"),
            },
        ),  # fmt: skip
        "events": _table(
            events,
            {
                **_columns("participant", "kind"),
                "detail": lambda e: json.dumps(e.detail, sort_keys=True),
                "at": attrgetter("at"),
            },
        ),  # fmt: skip
    }
    return list(studies), list(people), list(events), tables


def _columns(*names: str) -> dict[str, Callable[[Any], Any]]:
    """Columns that are the rows' attributes of the same names."""
    return {name: attrgetter(name) for name in names}


def _recruitment(key: str) -> Callable[[Any], Any]:
    return lambda participant: participant.recruitment.get(key)


def _table(rows: Sequence[Any], columns: dict[str, Callable[[Any], Any]]) -> pd.DataFrame:
    """One row per database row, each column its getter's value (the columns named even when there is no row)."""
    return pd.DataFrame([[get(row) for get in columns.values()] for row in rows], columns=list(columns))


def datasheet(studies: Any, people: Any, events: Any, tables: dict[str, pd.DataFrame]) -> dict[str, Any]:
    from importlib.metadata import version

    from coplay.core.version import __version__

    pages: dict[str, set[str]] = {}
    for e in events:  # each page's version is kept with the event of its being read (and agreed to)
        if e.kind in PAGE_EVENTS and isinstance(e.detail.get("page"), str):
            pages.setdefault(PAGE_EVENTS[e.kind], set()).add(e.detail["page"])
    by_condition: dict[str, Counter[str]] = {}
    for p in people:
        by_condition.setdefault(p.condition, Counter())[p.state] += 1
    return {
        "format": "coplay-study-data",
        "studies": [
            {"name": s.name, "study_file_sha256": s.sha256, "open": s.open, "arrivals": s.arrivals} for s in studies
        ],  # fmt: skip
        "tables": {
            name: {"rows": len(table), "columns": list(table.columns), "files": [f"{name}.parquet", f"{name}.csv"]}
            for name, table in tables.items()
        },  # fmt: skip
        "page_versions_shown": {page: sorted(hashes) for page, hashes in sorted(pages.items())},
        "participants_by_condition_and_state": {c: dict(n) for c, n in sorted(by_condition.items())},
        "exclusions_by_reason": dict(Counter(p.reason for p in people if p.state == "excluded")),
        "ended_otherwise_by_reason": dict(
            Counter(f"{p.state}: {p.reason}" for p in people if p.state in ("timed_out", "left"))
        ),  # fmt: skip
        "marked": dict(Counter(flag for p in people for flag in p.flags)),
        "versions": {"coplay": __version__, **{name: version(name) for name in ("sqlalchemy", "pandas", "pyarrow")}},
    }
