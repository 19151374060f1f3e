"""An online study's database: participants, their assignment, events, answers, trials and completion codes.

Everything a study learns about its participants is a row, committed before the server answers (so before the next
page is shown): a server killed at any moment loses nothing it had acknowledged. Through SQLAlchemy 2 the same code
runs on an SQLite file (the default, under ``--out``: nothing to start) and on PostgreSQL (``--db URL``, for a
study served by several processes).

A participant is known by the id the recruitment platform put in the URL. One who comes back with the same id
continues where they were: the same condition (or order), the next trial. Assignment (``coplay.online.assignment``)
counts those who completed a condition and those playing it within their time limit, under a lock on the study's
row, so that two arrivals at once are counted one after the other, in every process.

Nothing is deleted: an excluded, timed-out or departed participant keeps every row, with the reason.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import re
import secrets
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any

from sqlalchemy import JSON, DateTime, ForeignKey, Integer, String, UniqueConstraint, create_engine, event, select
from sqlalchemy.engine import Engine
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column

from coplay.core.errors import CoplayError
from coplay.online.assignment import least_counted, order_name, williams_orders
from coplay.online.participant_path import Progress

PARTICIPANT_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
RECRUITMENT_VALUE = re.compile(r"^[A-Za-z0-9_.:-]{0,128}$")
DETAIL_MAX = 4096  # bytes of one event's detail, as JSON
DATABASE_FILE = "study.sqlite"  # the default database, in the study's --out folder
# A participant's states; those in ENDED are final, and only ACTIVE ones within their time limit are counted.
ACTIVE = ("arrived", "screened", "consented", "practising", "playing", "asked")
ENDED = ("completed", "excluded", "timed_out", "left")


class StudyDataError(CoplayError, ValueError):
    """Input the study's database refuses: a participant id, an event, a request out of turn."""


def _now() -> datetime.datetime:
    return datetime.datetime.now(datetime.UTC)


class Base(DeclarativeBase):
    type_annotation_map = {dict[str, Any]: JSON, list[Any]: JSON}


class StudyRow(Base):
    """One row per study: the lock assignments are made under, and the study file's version."""

    __tablename__ = "studies"
    name: Mapped[str] = mapped_column(String(64), primary_key=True)
    sha256: Mapped[str] = mapped_column(String(64))
    arrivals: Mapped[int] = mapped_column(Integer, default=0)
    open: Mapped[bool] = mapped_column(default=True)


class Participant(Base):
    __tablename__ = "participants"
    __table_args__ = (UniqueConstraint("study", "arrival"),)
    id: Mapped[str] = mapped_column(String(64), primary_key=True)
    study: Mapped[str] = mapped_column(ForeignKey("studies.name"))
    arrival: Mapped[int] = mapped_column(Integer)  # its place in the order of arrival, from 0
    condition: Mapped[str] = mapped_column(String(200))  # between: the condition; within: the order's name
    order: Mapped[list[Any]] = mapped_column()  # the conditions it plays, in order
    state: Mapped[str] = mapped_column(String(16), default="arrived")
    trial: Mapped[int] = mapped_column(Integer, default=0)  # the next trial to play, counted over its conditions
    recruitment: Mapped[dict[str, Any]] = mapped_column()  # the recruitment platform's URL parameters
    flags: Mapped[list[Any]] = mapped_column(default=list)  # reasons it was marked (it still counts)
    reason: Mapped[str | None] = mapped_column(String(500), default=None)  # why it ended, if not completed
    completion_code: Mapped[str | None] = mapped_column(String(16), unique=True, default=None)
    key_hash: Mapped[str | None] = mapped_column(String(64), default=None)  # SHA-256 of their browser's key
    arrived_at: Mapped[datetime.datetime] = mapped_column(DateTime(timezone=True), default=_now)
    ended_at: Mapped[datetime.datetime | None] = mapped_column(DateTime(timezone=True), default=None)


class Event(Base):
    """What happened to a participant, in order: pages shown (with the page's hash), consent, pings, the tab hidden,
    disconnections, marks and exclusions."""

    __tablename__ = "events"
    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    participant: Mapped[str] = mapped_column(ForeignKey("participants.id"), index=True)
    kind: Mapped[str] = mapped_column(String(32))
    detail: Mapped[dict[str, Any]] = mapped_column()
    at: Mapped[datetime.datetime] = mapped_column(DateTime(timezone=True), default=_now)


class Answer(Base):
    __tablename__ = "answers"
    __table_args__ = (UniqueConstraint("participant", "questionnaire", "occasion", "item"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    participant: Mapped[str] = mapped_column(ForeignKey("participants.id"), index=True)
    questionnaire: Mapped[str] = mapped_column(String(64))
    occasion: Mapped[str] = mapped_column(String(100))  # "<condition> block 1", ..., "end" (participant_path)
    item: Mapped[str] = mapped_column(String(64))
    value: Mapped[dict[str, Any]] = mapped_column()  # {"value": ...}: JSON of any of the items' kinds
    at: Mapped[datetime.datetime] = mapped_column(DateTime(timezone=True), default=_now)


class TrialRow(Base):
    """A trial a participant played, pointing at its recording (which stays in coplay's format)."""

    __tablename__ = "trials"
    __table_args__ = (UniqueConstraint("participant", "recording", "recording_trial"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    participant: Mapped[str] = mapped_column(ForeignKey("participants.id"), index=True)
    condition: Mapped[str] = mapped_column(String(64))
    kind: Mapped[str] = mapped_column(String(16))  # "practice" or "play"
    number: Mapped[int] = mapped_column(Integer)  # the participant's trial number (play), or practice's
    recording: Mapped[str] = mapped_column(String(500))
    recording_trial: Mapped[int] = mapped_column(Integer)
    score: Mapped[int] = mapped_column(Integer)
    success: Mapped[bool] = mapped_column()
    complete: Mapped[bool] = mapped_column()
    partner: Mapped[str] = mapped_column(String(200), default="")  # the other seat's player (kind:name), if known
    at: Mapped[datetime.datetime] = mapped_column(DateTime(timezone=True), default=_now)


def engine_for(url: str) -> Engine:
    """An engine for ``url`` (``sqlite:///FILE`` or ``postgresql+psycopg://...``). SQLite waits for a lock rather
    than failing at once, and takes the write lock when a transaction begins, so an assignment counts and writes
    under one lock there too."""
    engine = create_engine(url, future=True)
    if engine.dialect.name == "sqlite":

        @event.listens_for(engine, "connect")
        def _sqlite(connection: Any, _: Any) -> None:
            connection.isolation_level = None  # the BEGIN below is ours
            connection.execute("PRAGMA busy_timeout = 10000")
            connection.execute("PRAGMA journal_mode = WAL")
            connection.execute("PRAGMA synchronous = FULL")  # a commit survives a power cut, as recordings do

        @event.listens_for(engine, "begin")
        def _begin(connection: Any) -> None:
            connection.exec_driver_sql("BEGIN IMMEDIATE")

    return engine


class StudyDatabase:
    """The database of one study (``name``, the study file's ``sha256``) with ``conditions``, assigned ``between``
    or ``within`` subjects from ``seed``, a participant counted while active for ``time_limit_minutes``."""

    def __init__(self, url: str, *, name: str, sha256: str, conditions: Sequence[str], assignment: str = "between",
                 seed: int = 0, time_limit_minutes: float = 60.0) -> None:  # fmt: skip
        if assignment not in ("between", "within"):
            raise ValueError(f"assignment must be 'between' or 'within', got {assignment!r}")
        self.engine = engine_for(url)
        self.name, self.conditions, self.assignment, self.seed = name, list(conditions), assignment, seed
        self.time_limit = datetime.timedelta(minutes=time_limit_minutes)
        Base.metadata.create_all(self.engine)
        with self.session() as db:
            row = db.get(StudyRow, name)
            if row is None:
                db.add(StudyRow(name=name, sha256=sha256, arrivals=0, open=True))
            elif row.sha256 != sha256:
                versions = f"{row.sha256[:12]}, now {sha256[:12]}"
                raise StudyDataError(f"the database holds study {name!r} from another version of its file "
                                     f"({versions}): give it another --out or --db")  # fmt: skip

    @contextmanager
    def session(self) -> Iterator[Session]:
        """A transaction, committed when the block ends (rolled back if it raises)."""
        with Session(self.engine, expire_on_commit=False) as db, db.begin():
            yield db

    # -- arrival and assignment ----------------------------------------------------------------------------------------
    def arrive(self, participant: str, recruitment: Mapping[str, str] | None = None, *,
               wanted: int | None = None) -> Participant:  # fmt: skip
        """The participant ``participant`` (their row, made and assigned if they are new). A returning participant
        gets their row back unchanged: the same condition, the next trial. A new one is refused (``StudyClosed``)
        when the study is closed, or (``StudyFull``) when ``wanted`` participants are counted already."""
        check_participant_id(participant)
        recruitment = dict(recruitment or {})
        for key, value in recruitment.items():
            if not isinstance(value, str) or not RECRUITMENT_VALUE.match(value) or not PARTICIPANT_ID.match(key):
                raise StudyDataError(f"recruitment parameter {key!r}: a value of letters, digits, '_.:-' is required")
        with self.session() as db:
            study = db.execute(select(StudyRow).where(StudyRow.name == self.name).with_for_update()).scalar_one()
            known = db.get(Participant, participant)
            if known is not None:
                if known.study != self.name:
                    raise StudyDataError(f"participant {participant!r} belongs to another study")
                return known
            if not study.open:
                raise StudyClosed(self.name)
            rows = self._counted_rows(db)
            counted = _count(rows, self.time_limit)
            # Under the lock, so that no two take the last place; counting only those past the entry check, so that
            # arrivals who never pass it (or a script's) do not fill the study.
            if wanted is not None and sum(_count(rows, self.time_limit, entered=True).values()) >= wanted:
                raise StudyFull(self.name)
            arrival = study.arrivals
            study.arrivals += 1
            if self.assignment == "between":
                condition = least_counted(self.conditions, counted, seed=self.seed, arrival=arrival)
                order = [condition]
            else:
                orders = {order_name(o, self.conditions): o for o in williams_orders(len(self.conditions))}
                condition = least_counted(list(orders), counted, seed=self.seed, arrival=arrival)
                order = [self.conditions[k] for k in orders[condition]]
            row = Participant(id=participant, study=self.name, arrival=arrival, condition=condition, order=order,
                              state="arrived", trial=0, recruitment=recruitment, flags=[])  # fmt: skip
            db.add(row)
            db.flush()
            detail = {"condition": condition, "order": order, "arrival": arrival, "counted": counted}
            db.add(Event(participant=participant, kind="assigned", detail=detail))
        return row

    def _counted(self, db: Session) -> dict[str, int]:
        """Per condition (or order): participants who completed it, and those active within their time limit."""
        return _count(self._counted_rows(db), self.time_limit)

    def _counted_rows(self, db: Session) -> list[Any]:
        return list(db.execute(select(Participant.condition, Participant.state, Participant.arrived_at)
                               .where(Participant.study == self.name)).all())  # fmt: skip

    # -- what happens to a participant ---------------------------------------------------------------------------------
    def _active(self, db: Session, participant: str) -> Participant:
        row = db.get(Participant, participant)
        if row is None or row.study != self.name:
            raise StudyDataError(f"no participant {participant!r} in this study")
        return row

    def record_event(self, participant: str, kind: str, detail: Mapping[str, Any] | None = None) -> None:
        if not re.fullmatch(r"[a-z_]{1,32}", kind):
            raise StudyDataError(f"an event's kind is 1 to 32 letters or '_', got {kind!r}")
        detail = dict(detail or {})
        try:
            size = len(json.dumps(detail, allow_nan=False))
        except (TypeError, ValueError) as error:
            raise StudyDataError(f"an event's detail must be finite JSON ({error})") from None
        if size > DETAIL_MAX:
            raise StudyDataError(f"an event's detail is at most {DETAIL_MAX} bytes of JSON, got {size}")
        with self.session() as db:
            self._active(db, participant)
            db.add(Event(participant=participant, kind=kind, detail=detail))

    def set_state(self, participant: str, state: str) -> None:
        if state not in ACTIVE:
            raise StudyDataError(f"a participant's state is one of {list(ACTIVE)} (or ended by its own call)")
        with self.session() as db:
            row = self._active(db, participant)
            if row.state not in ENDED:  # one that ended meanwhile (a page and the sweep race) keeps how it ended
                row.state = state

    def store_answer(self, participant: str, questionnaire: str, occasion: str, item: str, value: Any) -> None:
        """Keep one checked answer (``Question.check``'s value). Answering the same item on the same occasion again
        replaces nothing: the first answer stands, and a different second one is refused."""
        with self.session() as db:
            self._active(db, participant)
            self._put_answers(db, participant, questionnaire, occasion, {item: value})

    def store_answers(self, participant: str, questionnaire: str, occasion: str, answers: Mapping[str, Any]) -> None:
        """A questionnaire submitted whole (each value ``Question.check``'s): every answer and the ``answered``
        event that marks it done, in one transaction. Submitting the same answers again changes nothing; different
        ones are refused, and nothing of them is stored."""
        with self.session() as db:
            self._active(db, participant)
            if self._put_answers(db, participant, questionnaire, occasion, answers):
                db.add(Event(participant=participant, kind="answered",
                             detail={"questionnaire": questionnaire, "occasion": occasion}))  # fmt: skip

    @staticmethod
    def _put_answers(db: Session, participant: str, questionnaire: str, occasion: str,
                     answers: Mapping[str, Any]) -> int:  # fmt: skip
        """Add the ``answers`` not stored yet; how many. One stored already with another value is refused (the
        transaction, and so every answer of it, is rolled back)."""
        same = (Answer.participant == participant, Answer.questionnaire == questionnaire,
                Answer.occasion == occasion)  # fmt: skip
        there = {a.item: a.value for a in db.execute(select(Answer).where(*same, Answer.item.in_(list(answers))))
                 .scalars()}  # fmt: skip
        for item, value in answers.items():
            if item in there and there[item] != {"value": value}:
                raise StudyDataError(f"{questionnaire} {item} ({occasion}) is already answered")
        new = [item for item in answers if item not in there]
        for item in new:
            db.add(Answer(participant=participant, questionnaire=questionnaire, occasion=occasion, item=item,
                          value={"value": answers[item]}))  # fmt: skip
        return len(new)

    def progress(self, participant: str) -> Progress:
        """What the database holds of ``participant``'s way along their path (``coplay.online.participant_path``)."""
        with self.session() as db:
            row = self._active(db, participant)
            events = db.execute(select(Event.kind, Event.detail).where(Event.participant == participant)).all()
            whole = (TrialRow.participant == participant, TrialRow.kind == "practice", TrialRow.complete)
            practice = db.execute(select(TrialRow.number).where(*whole)).scalars()
            return Progress(events={kind for kind, _ in events}, practice_trials=len(set(practice)), trials=row.trial,
                            answered={(d["questionnaire"], d["occasion"]) for k, d in events if k == "answered"},
                            completed=row.completion_code is not None)  # fmt: skip

    def store_trial(self, participant: str, *, condition: str, kind: str, number: int, recording: str,
                    recording_trial: int, score: int, success: bool, complete: bool,
                    partner: str = "") -> bool:  # fmt: skip
        """A trial played (and recorded); a played, complete one moves the participant to their next trial. A trial
        already stored (the same recording's same trial) is not stored again: False."""
        if kind not in ("practice", "play"):
            raise StudyDataError(f"a trial is 'practice' or 'play', got {kind!r}")
        with self.session() as db:
            row = self._active(db, participant)
            there = select(TrialRow.id).where(TrialRow.participant == participant, TrialRow.recording == recording,
                                              TrialRow.recording_trial == recording_trial)  # fmt: skip
            if db.execute(there).first() is not None:
                return False
            db.add(TrialRow(participant=participant, condition=condition, kind=kind, number=number,
                            recording=recording, recording_trial=recording_trial, score=score, success=success,
                            complete=complete, partner=partner[:200]))  # fmt: skip
            if kind == "play" and complete and number == row.trial:
                row.trial = number + 1
        return True

    def bind(self, participant: str) -> str:
        """A new key for ``participant``'s browser (kept as its SHA-256; a browser that held the old one no longer
        can act for them); the key."""
        key = secrets.token_urlsafe(24)
        with self.session() as db:
            row = self._active(db, participant)
            again = row.key_hash is not None
            row.key_hash = hashlib.sha256(key.encode()).hexdigest()
            db.add(Event(participant=participant, kind="bound", detail={"again": again}))
        return key

    def holds_key(self, participant: str, key: str | None) -> bool:
        """Whether ``key`` is ``participant``'s browser's (compared in constant time)."""
        if not key:
            return False
        with self.session() as db:
            row = db.get(Participant, participant)
            stored = None if row is None or row.study != self.name else row.key_hash
        given = hashlib.sha256(key.encode()).hexdigest()
        return stored is not None and secrets.compare_digest(stored, given)

    def stored_trials(self, participant: str, recording: str) -> dict[int, bool]:
        """The trials of ``recording`` stored for ``participant``: each one's index there, and whether it counts."""
        with self.session() as db:
            found = select(TrialRow.recording_trial, TrialRow.complete).where(
                TrialRow.participant == participant, TrialRow.recording == recording)  # fmt: skip
            return {index: complete for index, complete in db.execute(found).all()}

    def supersede(self, participant: str, recording: str, recording_trial: int) -> None:
        """A stored trial that a resumed run played again: it stays, marked incomplete (the replay counts)."""
        with self.session() as db:
            same = (TrialRow.participant == participant, TrialRow.recording == recording,
                    TrialRow.recording_trial == recording_trial)  # fmt: skip
            row = db.execute(select(TrialRow).where(*same)).scalar_one()
            row.complete = False
            detail = {"recording": recording, "recording_trial": recording_trial, "number": row.number}
            db.add(Event(participant=participant, kind="superseded", detail=detail))

    def mark(self, participant: str, reason: str) -> None:
        """Flag a participant (a screening rule's ``mark``): they go on, and the export says why."""
        with self.session() as db:
            row = self._active(db, participant)
            row.flags = [*row.flags, reason[:500]]
            db.add(Event(participant=participant, kind="marked", detail={"reason": reason[:500]}))

    def end(self, participant: str, state: str, reason: str) -> None:
        """End a participant as ``excluded``, ``timed_out`` or ``left``, with the reason; every row stays."""
        if state not in ("excluded", "timed_out", "left"):
            raise StudyDataError(f"a participant ends as excluded, timed_out or left, got {state!r}")
        with self.session() as db:
            row = self._active(db, participant)
            if row.state in ENDED:
                return
            row.state, row.reason, row.ended_at = state, reason[:500], _now()
            db.add(Event(participant=participant, kind=state, detail={"reason": reason[:500]}))

    def complete(self, participant: str, *, trials_wanted: int, debriefed: dict[str, Any] | None = None) -> str:
        """The participant's completion code, once they have played ``trials_wanted`` trials; the same code when
        asked again. Refused for one who has not played them, or who was excluded. ``debriefed``: the detail of the
        ``debriefed`` event, kept in the same transaction as the code."""
        with self.session() as db:
            row = self._active(db, participant)
            if row.completion_code is not None:
                return row.completion_code
            if debriefed is not None:
                db.add(Event(participant=participant, kind="debriefed", detail=dict(debriefed)))
            if row.state in ENDED:
                raise StudyDataError(f"participant {participant!r} ended as {row.state}: no completion code")
            if row.trial < trials_wanted:
                raise StudyDataError(f"participant {participant!r} has played {row.trial} of {trials_wanted} trials")
            row.completion_code = secrets.token_hex(5).upper()
            row.state, row.ended_at = "completed", _now()
            db.add(Event(participant=participant, kind="completed", detail={"code": row.completion_code}))
            return row.completion_code

    def close_study(self) -> None:
        with self.session() as db:
            db.get_one(StudyRow, self.name).open = False

    def participant(self, participant: str) -> Participant | None:
        with self.session() as db:
            return db.get(Participant, participant)

    def counted(self) -> dict[str, int]:
        """Per condition (or order), the participants assignment counts: completed, or active within the limit."""
        with self.session() as db:
            return self._counted(db)

    def active(self) -> list[str]:
        """The participants who have not ended."""
        with self.session() as db:
            return list(db.execute(select(Participant.id).where(Participant.study == self.name,
                                                                Participant.state.in_(ACTIVE))).scalars())  # fmt: skip

    def events(self, participant: str, kind: str) -> list[dict[str, Any]]:
        """The details of ``participant``'s events of ``kind``, in order."""
        with self.session() as db:
            found = select(Event.detail).where(Event.participant == participant, Event.kind == kind).order_by(Event.id)
            return list(db.execute(found).scalars())

    def participants(self) -> list[Participant]:
        """Every participant of the study, in the order they arrived."""
        with self.session() as db:
            found = select(Participant).where(Participant.study == self.name).order_by(Participant.arrival)
            return list(db.execute(found).scalars())

    def scores(self) -> dict[str, tuple[int, float, int]]:
        """Per participant with a trial played whole (not practice): (trials, mean score, successes)."""
        with self.session() as db:
            rows = db.execute(select(TrialRow.participant, TrialRow.score, TrialRow.success)
                              .where(TrialRow.kind == "play", TrialRow.complete)).all()  # fmt: skip
        found: dict[str, list[tuple[int, bool]]] = {}
        for participant, score, success in rows:
            found.setdefault(participant, []).append((score, success))
        return {p: (len(t), sum(s for s, _ in t) / len(t), sum(w for _, w in t)) for p, t in found.items()}

    def is_open(self) -> bool:
        with self.session() as db:
            return db.get_one(StudyRow, self.name).open

    def counts(self) -> dict[str, dict[str, int]]:
        """Per condition (or order), participants by state."""
        with self.session() as db:
            rows = db.execute(select(Participant.condition, Participant.state)
                              .where(Participant.study == self.name)).all()  # fmt: skip
        found: dict[str, dict[str, int]] = {}
        for condition, state in rows:
            found.setdefault(condition, {}).setdefault(state, 0)
            found[condition][state] += 1
        return found


def _count(rows: Sequence[Any], time_limit: datetime.timedelta, *, entered: bool = False) -> dict[str, int]:
    """Per condition (or order) of ``rows`` (condition, state, arrived_at): those who completed it, and those
    active within ``time_limit`` of arriving (``entered``: only those past the entry check)."""
    since = _now() - time_limit
    counted: dict[str, int] = {}
    for condition, state, arrived in rows:
        if arrived.tzinfo is None:  # SQLite gives back naive UTC times
            arrived = arrived.replace(tzinfo=datetime.UTC)
        if state == "completed" or (state in ACTIVE and arrived >= since and not (entered and state == "arrived")):
            counted[condition] = counted.get(condition, 0) + 1
    return counted


class StudyClosed(StudyDataError):
    """The study is closed: no new participant is let in."""


class StudyFull(StudyDataError):
    """The study has the participants it wants (completed, or in it within the time limit): no new one is let in."""


def check_participant_id(participant: Any) -> str:
    if not isinstance(participant, str) or not PARTICIPANT_ID.match(participant):
        raise StudyDataError("a participant id is 1 to 64 letters, digits, '_', '.' or '-' (starting with a letter or "
                             f"digit), got {str(participant)[:80]!r}")  # fmt: skip
    return participant
