"""The online study's side of ``coplay serve --study``: participants, their game sessions, and the rules.

``StudyServer`` is what the study's pages (``coplay.web.study_app``) ask: let a participant in from their
recruitment link (``enter``), say which step of their path is theirs now (``where``, from the database alone:
``coplay.online.participant_path``), and give the game session of a play step (``open``). Each part of a
participant's study (their practice, each condition) is one ``WebSession`` with the id ``<participant>~<part>``,
playing the plan ``coplay.online.part_plans`` makes for it, in the folder ``OUT/<participant>/<part>`` (the folders
``coplay study-sim`` makes).

It watches each session (``SessionWatcher``): at the end of every trial it stores the trials the recording holds in
the database (so a trial's row is committed before its status reaches the page, and a trial recorded just before a
kill is stored when the session resumes), counts the trial's disconnection and the time the page was hidden during
it, applies the study's screening rules and its time limit, and, when the participant's path has moved on (a
questionnaire is due, the condition is over, they were excluded), sends the page on to its next step
(``CloseCode.NEXT``).
"""

from __future__ import annotations

import datetime
import logging
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from coplay.live import PLAN_FILE
from coplay.online.database import ACTIVE, ENDED, Participant, StudyDatabase, StudyDataError, check_participant_id
from coplay.online.part_plans import other_player, part_plan
from coplay.online.participant_path import PRACTICE, Step, current, first_trial, path
from coplay.online.study_file import Rule, Study
from coplay.web.messages import CloseCode
from coplay.web.sessions import (
    IDLE_S,
    ServeOptions,
    ServerFull,
    WebSession,
    close_sessions,
    has_played,
    stop_sessions,
    take_idle,
)

log = logging.getLogger("coplay.web")
SEPARATOR = "~"  # in a session's id, between the participant and the part: in neither's characters
PLAYING = ("countdown", "playing")  # the phases in which a hidden page counts as away from a trial
STATES = {"screening": "arrived", "consent": "screened", "instructions": "consented", "questionnaire": "asked",
          "debrief": "asked"}  # fmt: skip


def session_id(participant: str, part: str) -> str:
    return f"{participant}{SEPARATOR}{part}"


def split_session_id(sid: str) -> tuple[str, str] | None:
    """(participant, part) of a study session's id, or None for anything else."""
    participant, separator, part = sid.partition(SEPARATOR)
    if not separator:
        return None
    try:
        check_participant_id(participant)
    except StudyDataError:
        return None
    return participant, part


class StudyServer:
    """``study`` served into ``db`` and the folder ``options.out``, each session as ``options`` says (its maze,
    its partner's gains, at most ``options.max_sessions`` with a page at once)."""

    def __init__(self, study: Study, db: StudyDatabase, options: ServeOptions, *, idle_s: float = IDLE_S) -> None:
        self.study, self.db, self.options, self.idle_s = study, db, options, idle_s
        self.sessions: dict[str, WebSession] = {}
        self._closing: dict[str, WebSession] = {}  # put away, but their thread has not ended yet
        self._lock = threading.Lock()
        self._hidden_since: dict[str, float] = {}  # session id -> time.monotonic() its page was hidden in a trial
        self._hidden_s: dict[str, float] = {}  # session id -> seconds hidden in the trial in progress
        self._paths: dict[tuple[str, ...], list[Step]] = {}

    # -- participants --------------------------------------------------------------------------------------------------
    def enter(self, parameters: Mapping[str, str], key: str | None = None) -> tuple[str, str | None]:
        """The participant of a recruitment link's URL ``parameters``, and a new key for this browser (None when
        ``key``, the browser's, is theirs already). A new participant is let in and assigned. One who comes back in
        another browser (or without its key) is bound to it again only if the link carries the recruitment
        parameters they arrived with (a platform's session id is known to them alone); a study whose link has
        none binds again by the id. Raises ``StudyDataError`` (no id, a bad one, parameters that differ),
        ``StudyClosed`` or ``StudyFull`` for a new one."""
        first, *others = self.study.id_parameters
        participant = parameters.get(first)
        if not participant:
            raise StudyDataError(f"the study is entered from its recruitment link, which carries your id as {first}")
        check_participant_id(participant)
        recruitment = {name: parameters[name] for name in others if name in parameters}
        known = self.db.participant(participant)
        if known is None:
            self.db.arrive(participant, recruitment, wanted=self.study.participants_wanted)
            return participant, self.db.bind(participant)
        if self.db.holds_key(participant, key):
            return participant, None
        if any(recruitment.get(name) != value for name, value in known.recruitment.items()):
            raise StudyDataError(f"{participant} is in this study already, from another browser: go on there, or "
                                 "open the link your recruitment site gave you")  # fmt: skip
        return participant, self.db.bind(participant)

    def allowed(self, participant: str, key: str | None) -> bool:
        """Whether the browser holding ``key`` may act for ``participant``."""
        return self.db.holds_key(participant, key)

    def path(self, order: list[str]) -> list[Step]:
        key = tuple(order)
        if key not in self._paths:
            self._paths[key] = path(self.study, order)
        return self._paths[key]

    def where(self, participant: str) -> tuple[Participant, Step | None]:
        """The participant's row and the step of their path that is theirs now (None once they were excluded,
        timed out or left). A participant past the study's time limit is ended here as ``timed_out``."""
        row = self.db.participant(participant)
        if row is None or row.study != self.study.name:
            raise StudyDataError(f"no participant {participant!r} in this study: start from the recruitment link")
        if row.state in ACTIVE and self._over_time(row):
            self.end(participant, "timed_out", f"over the study's time limit of {self.study.time_limit_minutes:g} min")
            row = self.db.participant(participant) or row
        if row.state in ENDED and row.state != "completed":
            return row, None
        step = current(self.path(row.order), self.db.progress(participant))
        state = STATES.get(step.kind) or ("practising" if step.part == PRACTICE else "playing")
        if step.kind != "complete" and row.state != state:
            self.db.set_state(participant, state)
        return row, step

    def step_name(self, row: Participant) -> str:
        """The name of the step ``row``'s participant is at (for the dashboard; no rule is applied)."""
        return current(self.path(row.order), self.db.progress(row.id)).name

    def _over_time(self, row: Participant) -> bool:
        arrived = row.arrived_at if row.arrived_at.tzinfo else row.arrived_at.replace(tzinfo=datetime.UTC)
        limit = datetime.timedelta(minutes=self.study.time_limit_minutes)
        return datetime.datetime.now(datetime.UTC) - arrived > limit

    def end(self, participant: str, state: str, reason: str) -> None:
        """End ``participant`` (excluded, timed out, left) with ``reason``; their sessions stop, their pages go on
        to the page that says so."""
        self.db.end(participant, state, reason)
        log.info("participant %s %s: %s", participant, state, reason)
        for sid, session in list(self.sessions.items()):
            if sid.startswith(participant + SEPARATOR):
                session.stop.set()
                session.send_pages_on(CloseCode.NEXT)

    # -- game sessions -------------------------------------------------------------------------------------------------
    def open(self, sid: str) -> WebSession | None:
        """The game session ``sid`` for a page connecting to it, made (or resumed from its folder) if need be; None
        unless it is the participant's step now. Raises ``ServerFull`` for a new one beyond ``max_sessions``."""
        split = split_session_id(sid)
        if split is None:
            return None
        participant, part = split
        try:
            row, step = self.where(participant)
        except StudyDataError:
            return None
        if step is None or step.kind != "play" or step.part != part:
            return None
        with self._lock:
            session = self.sessions.get(sid)
            if session is not None and not session.done:
                return session
            closing = self._closing.pop(sid, None)
            if closing is not None and closing.thread.is_alive():  # still stopping (offline updates): no second one
                self._closing[sid] = closing
                raise ServerFull(sid)
            if sum(s.has_page for s in self.sessions.values()) >= self.options.max_sessions:
                raise ServerFull(sid)
            session = self._session(sid, row, part)
            self.sessions[sid] = session
        if session.resume:
            self.store_trials(session)  # what a kill left recorded and unstored, stored before anything is played
        session.start()
        log.info("session %s started", sid)
        return session

    def _session(self, sid: str, row: Participant, part: str) -> WebSession:
        folder = self.options.out / row.id / part
        plan = part_plan(self.study, participant=row.id, arrival=row.arrival, order=row.order, part=part,
                         person=f"browser-human:{row.id}")  # fmt: skip
        started = (folder / PLAN_FILE).exists()
        # A protocol's run is checkpointed before its first trial; a partner's plan holds nothing until one is played.
        resume = started and (plan.protocol is not None or has_played(folder, plan))
        if started and not resume:
            (folder / PLAN_FILE).unlink()  # the plan of a session that never played: it is made again, the same
        return WebSession(sid, plan, self.options, resume=resume, out=folder, watcher=self)

    def put_away(self) -> list[str]:
        """Stop the sessions that are done or that no page has been at for ``idle_s`` (their folders stay: a
        participant who comes back resumes), and end the participants past the time limit; the sessions' ids."""
        gone = take_idle(self.sessions, self._lock, self.idle_s)
        for sid, session in gone.items():
            session.close()
            if session.thread.is_alive():  # it did not stop in time: it keeps its folder until it has
                with self._lock:
                    self._closing[sid] = session
        for participant in self.db.active():
            self.where(participant)  # the time limit
        return list(gone)

    def stopping(self) -> None:
        """The server is stopping: every session stops now."""
        stop_sessions(self.sessions)

    def close(self) -> None:
        close_sessions(self.sessions)

    # -- what a session says (SessionWatcher) --------------------------------------------------------------------------
    def visibility(self, session: WebSession, seat: str, hidden: bool) -> None:
        now = time.monotonic()
        if hidden and session.seats.of(seat).phase in PLAYING:
            self._hidden_since.setdefault(session.id, now)
        elif not hidden and session.id in self._hidden_since:
            away = now - self._hidden_since.pop(session.id)
            self._hidden_s[session.id] = self._hidden_s.get(session.id, 0.0) + away

    def trial_ended(self, session: WebSession, row: dict[str, Any]) -> CloseCode | None:
        participant, part = split_session_id(session.id) or ("", "")
        self.store_trials(session)
        trial = {"part": part, "trial": row.get("trial")}
        since = self._hidden_since.pop(session.id, None)
        hidden = self._hidden_s.pop(session.id, 0.0) + (time.monotonic() - since if since is not None else 0.0)
        if hidden > 0:
            self.db.record_event(participant, "hidden", {**trial, "seconds": round(hidden, 3)})
            away, rule = sum(e["seconds"] for e in self.db.events(participant, "hidden")), self.study.hidden
            self._check(participant, rule, "hidden", f"the page hidden for {away:.1f} s during trials",
                        rule is not None and away > rule.limit)  # fmt: skip
        if session.seats.fault() is not None:
            self.db.record_event(participant, "disconnected", trial)
            drops, rule = len(self.db.events(participant, "disconnected")), self.study.disconnections
            self._check(participant, rule, "disconnected", f"{drops} disconnections during trials",
                        rule is not None and drops >= rule.limit)  # fmt: skip
        _, step = self.where(participant)
        if step is None:
            session.stop.set()
        return CloseCode.NEXT if step is None or step.kind != "play" or step.part != part else None

    def finished(self, session: WebSession) -> None:
        self.store_trials(session)  # a resumed session whose trials were all recorded ends at once: they are stored
        session.send_pages_on(CloseCode.NEXT)

    def _check(self, participant: str, rule: Rule | None, kind: str, reason: str, broken: bool) -> None:
        """Apply ``rule`` where it is ``broken`` (more seconds hidden than its limit, as many disconnections as its
        count): mark the participant (once per rule) or exclude them, with ``reason``."""
        if rule is None or not broken:
            return
        because = f"{kind}: {reason}"
        if rule.action == "exclude":
            self.end(participant, "excluded", because)
            return
        row = self.db.participant(participant)
        if row is not None and not any(flag.startswith(f"{kind}:") for flag in row.flags):
            self.db.mark(participant, because)

    def store_trials(self, session: WebSession) -> None:
        """Store the trials ``session``'s recording holds that the database does not yet (each once): the trial just
        ended, and any recorded before a kill that the database missed.

        A trial cut short is stored as incomplete, with the number of the trial it was. A resumed protocol run plays
        again what its last checkpoint had not seen (a test step is played whole again): of the trials recorded
        twice, the last is the one that counts, and an earlier one already stored is marked superseded
        (incomplete), so that each of the participant's trial numbers is played once."""
        from coplay.play.recording import played_key, summaries

        participant, part = split_session_id(session.id) or ("", "")
        record = Path(session.live.record)
        if not record.is_dir():
            return
        row = self.db.participant(participant)
        if row is None:
            return
        base = 0 if part == PRACTICE else first_trial(self.study, row.order, part)
        recording = str(record.relative_to(self.options.out))
        entries = sorted(summaries(record).trials, key=lambda t: t.index)
        last = {played_key(e.entry): e.index for e in entries if e.complete}  # the one of each trial that counts
        numbers: dict[Any, int] = {}
        for entry in entries:
            if entry.complete:
                numbers.setdefault(played_key(entry.entry), base + len(numbers))
        stored = self.db.stored_trials(participant, recording)
        kind, other = ("practice" if part == PRACTICE else "play"), session.plan.other_seat
        for entry in entries:
            key = played_key(entry.entry)
            counts = entry.complete and last[key] == entry.index
            if entry.index in stored:
                if entry.complete and not counts and stored[entry.index]:
                    self.db.supersede(participant, recording, entry.index)
                continue
            self.db.store_trial(participant, condition=part, kind=kind, number=numbers.get(key, base + len(numbers)),
                                recording=recording, recording_trial=entry.index,
                                score=int(entry.entry.get("score") or 0), success=bool(entry.entry.get("success")),
                                complete=counts, partner=other_player(entry.entry, other))  # fmt: skip
