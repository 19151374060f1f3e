"""An online study as data: ``STUDY.toml``, read and checked whole before anything is served.

A study file names its conditions (each what a ``LivePlan`` plays: a seat, a partner or a protocol to learn by,
trials in blocks), how participants are assigned to them, the participant's path (consent, instructions,
practice, the condition's blocks, questionnaires after chosen blocks and at the end, a debrief), the recruitment
platform's URL parameters and completion redirect, the screening and exclusion rules, and the limits::

    [study]
    name = "demo"
    seed = 0
    assignment = "between"            # or "within": every condition, in a balanced Latin-square order
    participants_per_condition = 4    # between; within: participants = 8
    time_limit_minutes = 20
    preset = "paper"

    [[condition]]
    name = "expert"
    seat = "tilt_y"                   # the person's seat
    partner = "scripted:expert"       # or protocol = "co-learning" (and from = "agent.pt", beside the study)
    blocks = 2
    trials_per_block = 3              # with a protocol, its own blocks

    [pages]                           # Markdown files beside the study; each one's hash is kept per participant
    consent = "consent.md"
    instructions = "instructions.md"
    debrief = "debrief.md"

    [practice]
    trials = 2
    partner = "scripted:expert"

    [[questionnaire]]
    name = "workload"
    after_blocks = [1]                # and/or at_end = true
    template = "nasa-tlx"             # or [[questionnaire.item]] tables (coplay.online.questions)

    [recruitment]
    id_parameters = ["PROLIFIC_PID", "STUDY_ID", "SESSION_ID"]   # the first is the participant's id
    redirect = "https://app.prolific.com/submissions/complete?cc={code}"

    [screening]
    max_round_trip_ms = 250           # measured by pings at entry; refused above
    hidden = {seconds = 10, action = "exclude"}      # the tab hidden during a trial
    disconnections = {count = 3, action = "mark"}

``Study.load(path)`` raises ``ConfigError`` naming the file, the table and what is wrong: an unknown key (with the
keys it takes), a missing page, a condition that names both or neither of a partner and a protocol, a balance that
cannot be kept (within subjects, a number of participants the Latin square's orders do not divide).
"""

from __future__ import annotations

import hashlib
import math
import re
import tomllib
from collections.abc import Collection
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from coplay.core.errors import ConfigError
from coplay.online.assignment import williams_orders
from coplay.online.questions import Question, question_from

NAME = re.compile(r"^[a-z0-9][a-z0-9_-]{0,63}$")
PARAMETER = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,63}$")
SEATS = ("tilt_x", "tilt_y")
TEMPLATES = {"nasa-tlx": "nasa_tlx.toml"}
ACTIONS = ("mark", "exclude")
PAGES = ("consent", "instructions", "debrief")
PAGE_MAX = 1_000_000  # bytes of one page
STUDY_KEYS = {"name", "seed", "assignment", "participants_per_condition", "time_limit_minutes", "preset", "max_frames"}


@dataclass(frozen=True)
class Condition:
    name: str
    seat: str
    partner: str | None
    protocol: str | None
    agent: Path | None
    block_trials: tuple[int, ...]  # the trials of each block: a partner's blocks, or a protocol's (cut at rests)

    @property
    def blocks(self) -> int:
        return len(self.block_trials)

    @property
    def trials(self) -> int:
        return sum(self.block_trials)


@dataclass(frozen=True)
class Page:
    name: str
    path: Path
    text: str
    sha256: str


@dataclass(frozen=True)
class Questionnaire:
    name: str
    after_blocks: tuple[int, ...]
    at_end: bool
    items: tuple[Question, ...]


@dataclass(frozen=True)
class Rule:
    """A screening rule: beyond ``limit`` (seconds hidden, disconnections) a participant is marked or excluded."""

    limit: float
    action: str


@dataclass(frozen=True)
class Study:
    path: Path
    sha256: str  # of the study file itself
    name: str
    seed: int
    assignment: str
    participants_per_condition: int  # between subjects; within, the participants wanted in all
    time_limit_minutes: float
    preset: str
    max_frames: int | None
    conditions: tuple[Condition, ...]
    pages: dict[str, Page]
    practice_trials: int
    practice_partner: str
    questionnaires: tuple[Questionnaire, ...]
    id_parameters: tuple[str, ...]
    redirect: str | None
    max_round_trip_ms: float | None
    hidden: Rule | None
    disconnections: Rule | None

    @property
    def orders(self) -> list[tuple[int, ...]]:
        """Within subjects, the orders participants are given (a balanced Latin square's rows)."""
        return williams_orders(len(self.conditions))

    @property
    def participants_wanted(self) -> int:
        if self.assignment == "within":
            return self.participants_per_condition
        return self.participants_per_condition * len(self.conditions)

    @classmethod
    def load(cls, path: str | Path) -> Study:
        path = Path(path)
        try:
            raw = path.read_bytes()
        except OSError as error:
            raise ConfigError(f"{path}: cannot read the study file ({error.strerror or error})") from None
        try:
            data = tomllib.loads(raw.decode())
        except (UnicodeDecodeError, tomllib.TOMLDecodeError) as error:
            raise ConfigError(f"{path}: not a TOML study file ({error})") from None
        return _study(data, path, hashlib.sha256(raw).hexdigest())


def _study(data: dict[str, Any], path: Path, sha256: str) -> Study:
    where = str(path)
    _keys(data, where, {"study", "condition", "pages", "practice", "questionnaire", "recruitment", "screening"},
          required={"study", "condition", "pages"})  # fmt: skip
    head = _table(data["study"], f"{where} [study]", STUDY_KEYS, required={"name", "participants_per_condition"})
    here = f"{where} [study]"
    name = _name(head["name"], f"{here} name")
    seed = _int(head.get("seed", 0), f"{here} seed", 0, 2**31 - 1)
    assignment = head.get("assignment", "between")
    if assignment not in ("between", "within"):
        raise ConfigError(f"{here}: assignment must be 'between' or 'within', got {assignment!r}")
    wanted = _int(head["participants_per_condition"], f"{here} participants_per_condition", 1, 100_000)
    limit = _number(head.get("time_limit_minutes", 60), f"{here} time_limit_minutes", 1, 24 * 60)
    preset = head.get("preset", "paper")
    from coplay.core.config import PRESETS

    if preset not in PRESETS:
        raise ConfigError(f"{here}: preset must be one of {sorted(PRESETS)}, got {preset!r}")
    max_frames = head.get("max_frames")
    if max_frames is not None:
        max_frames = _int(max_frames, f"{here} max_frames", 1, 100_000)
    conditions = _conditions(data["condition"], path)
    if assignment == "within":
        orders = len(williams_orders(len(conditions)))
        if wanted % orders:
            raise ConfigError(f"{here}: within subjects, {len(conditions)} conditions have {orders} orders (a balanced "
                              f"Latin square), so participants_per_condition (the participants in all) must be a "
                              f"multiple of {orders}, got {wanted}")  # fmt: skip
    pages = _pages(data["pages"], path)
    practice = _table(data.get("practice", {}), f"{where} [practice]", {"trials", "partner"})
    practice_trials = _int(practice.get("trials", 0), f"{where} [practice] trials", 0, 100)
    practice_partner = _partner(practice.get("partner", "scripted:expert"), path, f"{where} [practice] partner")
    questionnaires = _questionnaires(data.get("questionnaire", []), path, conditions)
    recruitment = _table(data.get("recruitment", {}), f"{where} [recruitment]", {"id_parameters", "redirect"})
    ids = recruitment.get("id_parameters", ["participant"])
    if not isinstance(ids, list) or not ids or not all(isinstance(p, str) and PARAMETER.match(p) for p in ids):
        raise ConfigError(f"{where} [recruitment]: id_parameters must be a list of URL parameter names (letters, "
                          f"digits, '_'), the participant's id first, got {ids!r}")  # fmt: skip
    redirect = recruitment.get("redirect")
    if redirect is not None and (not isinstance(redirect, str) or not re.match(r"^https://[^\s{}]+\{code\}", redirect)
                                 or redirect.count("{") != 1):  # fmt: skip
        raise ConfigError(f"{where} [recruitment]: redirect must be an https:// URL holding {{code}} once, got "
                          f"{redirect!r}")  # fmt: skip
    screening = _table(data.get("screening", {}), f"{where} [screening]",
                       {"max_round_trip_ms", "hidden", "disconnections"})  # fmt: skip
    rtt = screening.get("max_round_trip_ms")
    if rtt is not None:
        rtt = _number(rtt, f"{where} [screening] max_round_trip_ms", 1, 10_000)
    hidden = _rule(screening.get("hidden"), "seconds", f"{where} [screening] hidden")
    drops = _rule(screening.get("disconnections"), "count", f"{where} [screening] disconnections")
    return Study(path, sha256, name, seed, assignment, wanted, limit, preset, max_frames, conditions, pages,
                 practice_trials, practice_partner, questionnaires, tuple(ids), redirect, rtt, hidden,
                 drops)  # fmt: skip


def _conditions(data: Any, path: Path) -> tuple[Condition, ...]:
    if not isinstance(data, list) or not data:
        raise ConfigError(f"{path}: a study needs one or more [[condition]] tables")
    found, names = [], set()
    for number, table in enumerate(data, 1):
        where = f"{path} [[condition]] {number}"
        table = _table(table, where, {"name", "seat", "partner", "protocol", "from", "blocks", "trials_per_block"},
                       required={"name", "seat"})  # fmt: skip
        name = _name(table["name"], f"{where} name")
        if name in names:
            raise ConfigError(f"{where}: a second condition named {name!r}")
        names.add(name)
        seat = table["seat"]
        if seat not in SEATS:
            raise ConfigError(f"{where}: seat must be one of {list(SEATS)}, got {seat!r}")
        partner, protocol = table.get("partner"), table.get("protocol")
        if (partner is None) == (protocol is None):
            raise ConfigError(f"{where}: give the other seat a partner or a protocol (a learning agent), not both "
                              "or neither")  # fmt: skip
        agent = None
        if protocol is not None:
            protocol = _spec(protocol, f"{where} protocol")
            if "blocks" in table or "trials_per_block" in table:
                raise ConfigError(f"{where}: a protocol has its own blocks: blocks and trials_per_block go with a "
                                  "partner")  # fmt: skip
            if "from" in table:
                agent = _beside(table["from"], path, f"{where} from")
        elif "from" in table:
            raise ConfigError(f"{where}: from names the agent a protocol starts from: give protocol too")
        else:
            partner = _partner(partner, path, f"{where} partner")
        if protocol is not None:
            protocol, block_trials = _protocol_blocks(protocol, path, where)
        else:
            blocks = _int(table.get("blocks", 1), f"{where} blocks", 1, 100)
            block_trials = (_int(table.get("trials_per_block", 10), f"{where} trials_per_block", 1, 1000),) * blocks
        found.append(Condition(name, seat, partner, protocol, agent, block_trials))
    return tuple(found)


def _protocol_blocks(protocol: str, study: Path, where: str) -> tuple[str, tuple[int, ...]]:
    """A protocol's name (or its file beside the study, as a path) and the trials of each block it plays with a
    person: its train and test steps' trials, cut after each step with a rest. A study counts a participant's trials
    in advance, so a step that counts frames is refused."""
    from trainers.protocol import ProtocolError, load_protocol

    beside = study.resolve().parent / protocol
    try:
        loaded = load_protocol(beside if beside.is_file() else protocol)
    except ProtocolError as error:
        raise ConfigError(f"{where} protocol: {error}") from None
    blocks, trials = [], 0
    for step in loaded.schedule():
        if step.kind == "train" and step.frames:
            raise ConfigError(f"{where}: protocol {protocol!r} has a train step that counts frames; a study counts "
                              "each participant's trials in advance, so its steps must count trials")  # fmt: skip
        trials += step.trials
        if step.rest and trials:
            blocks.append(trials)
            trials = 0
    if trials:
        blocks.append(trials)
    if not blocks:
        raise ConfigError(f"{where}: protocol {protocol!r} plays no trial with the person")
    return (str(beside) if beside.is_file() else protocol), tuple(blocks)


def _pages(data: Any, path: Path) -> dict[str, Page]:
    table = _table(data, f"{path} [pages]", set(PAGES), required=set(PAGES))
    pages = {}
    for name in PAGES:
        file = _beside(table[name], path, f"{path} [pages] {name}")
        raw = file.read_bytes()
        if len(raw) > PAGE_MAX:
            raise ConfigError(f"{file}: a page of at most {PAGE_MAX} bytes, got {len(raw)}")
        try:
            text = raw.decode()
        except UnicodeDecodeError:
            raise ConfigError(f"{file}: a page must be UTF-8 Markdown") from None
        pages[name] = Page(name, file, text, hashlib.sha256(raw).hexdigest())
    return pages


def _questionnaires(data: Any, path: Path, conditions: tuple[Condition, ...]) -> tuple[Questionnaire, ...]:
    if not isinstance(data, list):
        raise ConfigError(f"{path}: questionnaires are [[questionnaire]] tables")
    found, names = [], set()
    fewest_blocks = min(c.blocks for c in conditions)
    for number, table in enumerate(data, 1):
        where = f"{path} [[questionnaire]] {number}"
        table = _table(table, where, {"name", "after_blocks", "at_end", "template", "item"}, required={"name"})
        name = _name(table["name"], f"{where} name")
        if name in names:
            raise ConfigError(f"{where}: a second questionnaire named {name!r}")
        names.add(name)
        after = table.get("after_blocks", [])
        if not isinstance(after, list) or not all(isinstance(b, int) and not isinstance(b, bool) and b >= 1
                                                  for b in after):  # fmt: skip
            raise ConfigError(f"{where}: after_blocks must be a list of block numbers from 1, got {after!r}")
        if any(b > fewest_blocks for b in after):
            raise ConfigError(f"{where}: after_blocks {after} names a block a condition does not have (the fewest "
                              f"is {fewest_blocks})")  # fmt: skip
        at_end = table.get("at_end", not after)
        if not isinstance(at_end, bool):
            raise ConfigError(f"{where}: at_end must be true or false")
        if not after and not at_end:
            raise ConfigError(f"{where}: asked after no block and not at the end: it is never asked")
        if ("template" in table) == ("item" in table):
            raise ConfigError(f"{where}: give a template ({sorted(TEMPLATES)}) or [[questionnaire.item]] tables")
        if "template" in table:
            template = table["template"]
            if template not in TEMPLATES:
                raise ConfigError(f"{where}: template must be one of {sorted(TEMPLATES)}, got {template!r}")
            text = (resources.files("coplay.online") / "templates" / TEMPLATES[template]).read_text()
            raw_items, item_where = tomllib.loads(text)["item"], f"the {template} template"
        else:
            raw_items, item_where = table["item"], where
        if not isinstance(raw_items, list) or not raw_items:
            raise ConfigError(f"{where}: a questionnaire needs one or more items")
        items = tuple(question_from(item, f"{item_where} item {k}") for k, item in enumerate(raw_items, 1))
        ids = [q.id for q in items]
        if len(set(ids)) != len(ids):
            raise ConfigError(f"{where}: item ids must differ, got {ids}")
        found.append(Questionnaire(name, tuple(sorted(set(after))), at_end, items))
    return tuple(found)


def _rule(data: Any, unit: str, where: str) -> Rule | None:
    if data is None:
        return None
    table = _table(data, where, {unit, "action"}, required={unit, "action"})
    limit = _number(table[unit], f"{where} {unit}", 0, 86_400)
    if table["action"] not in ACTIONS:
        raise ConfigError(f"{where}: action must be one of {list(ACTIONS)}, got {table['action']!r}")
    return Rule(limit, table["action"])


# -- small checks ------------------------------------------------------------------------------------------------------


def _keys(data: Any, where: str, allowed: set[str], required: Collection[str] = ()) -> None:
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: a table is required, got {type(data).__name__}")
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; it takes {sorted(allowed)}")
    missing = sorted(set(required) - set(data))
    if missing:
        raise ConfigError(f"{where}: missing {missing}")


def _table(data: Any, where: str, allowed: set[str], required: Collection[str] = ()) -> dict[str, Any]:
    _keys(data, where, allowed, required)
    return dict(data)


def _name(value: Any, where: str) -> str:
    if not isinstance(value, str) or not NAME.match(value):
        raise ConfigError(f"{where}: 1 to 64 lower-case letters, digits, '_' or '-', got {value!r}")
    return value


def _spec(value: Any, where: str) -> str:
    if not isinstance(value, str) or not value.strip() or len(value) > 500:
        raise ConfigError(f"{where}: a spec such as 'scripted:expert', got {value!r}")
    return value


def _partner(value: Any, study: Path, where: str) -> str:
    """A partner spec; a learned agent's file (``learned:agent.pt``) is one beside the study, named by its path."""
    spec = _spec(value, where)
    kind, _, file = spec.partition(":")
    if kind.strip() == "learned" and file:
        return f"learned:{_beside(file, study, where)}"
    return spec


def _int(value: Any, where: str, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ConfigError(f"{where}: a whole number in [{low}, {high}], got {value!r}")
    return value


def _number(value: Any, where: str, low: float, high: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{where}: a finite number, got {value!r}")
    if not low <= value <= high:
        raise ConfigError(f"{where}: in [{low:g}, {high:g}], got {value!r}")
    return float(value)


def _beside(value: Any, study: Path, where: str) -> Path:
    """A file named relative to the study file's folder, that exists and stays inside it."""
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{where}: a file name beside the study, got {value!r}")
    folder = study.resolve().parent
    file = (folder / value).resolve()
    if folder not in file.parents:
        raise ConfigError(f"{where}: {value!r} is outside the study's folder {folder}")
    if not file.is_file():
        raise ConfigError(f"{where}: {value!r}: no such file beside the study ({file})")
    return file
