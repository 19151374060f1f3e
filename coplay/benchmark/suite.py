"""Partner suites: versioned, held-out populations of partners to evaluate an agent against.

A suite is data (``coplay/benchmark/suites/NAME.toml``): which partners fill
each seat, how each is built, the session seed every evaluation plays with,
and each partner's place on the suite's difficulty ladder. The ladder is fixed
by a rule that uses no learned agent: members are ranked by their success, then
score, next to ``scripted:expert`` in the other seat, measured on the suite's
own seeds and stored with the suite (a test measures it again).

A suite's personas are outside the training table (``partners/personas.toml``)
that coplay's own training draws from; a test enforces that the two are
disjoint, by name and by traits.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from coplay.core.config import MazeConfig
from coplay.core.errors import ConfigError
from coplay.core.files import read_text
from coplay.env import SEATS, check_seat
from coplay.play.partner import Partner
from partners.registry import make_partner
from partners.scripted import Persona, ScriptedHuman, persona_from_table

KINDS = ("persona", "strategy", "convention", "waypoint", "proxy", "learned")
SCRIPTED = ("persona", "strategy", "convention")  # built from a persona of the suite's own table


@dataclass(frozen=True)
class Member:
    """One partner of a suite, for one seat.

    Attributes:
        name: the partner's name in the suite (a partner that fills both seats is a member of each).
        kind: one of ``KINDS``: ``persona``, ``strategy``, ``convention`` (scripted, from the suite's own
            personas), ``waypoint``, ``proxy`` or ``learned``.
        seat: the seat it fills.
        description: a line about it, for people.
        rung: its place on the ladder for this seat: 0 is the easiest to play with (-1: not yet measured).
        expert_success: its success rate next to ``scripted:expert``, in [0, 1], as the suite measured it (NaN
            before).
        expert_score: its mean score next to ``scripted:expert``, as the suite measured it (NaN before).
        persona: a scripted member's persona (None for the other kinds).
        spec: a waypoint's partner spec (None for the other kinds).
        file: a proxy's or learned agent's file, shipped with the suite (None for the other kinds).
    """

    name: str
    kind: str
    seat: str
    description: str
    rung: int
    expert_success: float
    expert_score: float
    persona: Persona | None = None
    spec: str | None = None
    file: Path | None = None

    def make(self, config: MazeConfig, seat: str | None = None) -> Partner:
        """A fresh partner object for this member, on the maze ``config``.

        Args:
            config: the maze it plays.
            seat: the seat it is wanted for, checked against the one it fills (None: not checked).

        Returns:
            A new ``Partner``, not yet reset.

        Raises:
            ConfigError: a ``seat`` it does not fill, or a spec ``make_partner`` refuses.
            FileError: a proxy's or agent's file that cannot be used.
        """
        if seat is not None and check_seat(seat) != self.seat:
            raise ConfigError(f"suite member {self.name!r} fills {self.seat}, not {seat}")
        if self.persona is not None:
            return ScriptedHuman(self.persona, config=config)
        if self.spec is not None:
            return make_partner(self.spec, config, seat=self.seat)
        assert self.file is not None
        return make_partner(f"{self.kind}:{self.file}", config, seat=self.seat)


@dataclass(frozen=True)
class Suite:
    """A versioned partner population: ``members(seat)`` are the partners that fill ``seat``.

    Attributes:
        name: the suite's name (``eval-v1``).
        version: its version; any change to the suite makes a new one (eval-v2), never a new eval-v1.
        description: a paragraph about it, for people.
        seed: every evaluation's session seed: the same trials for every agent.
        default_trials: the trials an evaluation plays with each member unless told otherwise.
        by_seat: each seat's members, easiest first (by rung).
    """

    name: str
    version: int
    description: str
    seed: int
    default_trials: int
    by_seat: Mapping[str, tuple[Member, ...]] = field(default_factory=dict)

    def members(self, seat: str) -> tuple[Member, ...]:
        """The partners that fill ``seat``, easiest first (by rung).

        Args:
            seat: ``"tilt_x"`` or ``"tilt_y"``.

        Returns:
            The members, by rung.

        Raises:
            ConfigError: an unknown seat.
        """
        return self.by_seat[check_seat(seat)]

    def personas(self) -> dict[str, Persona]:
        """Every persona the suite builds its scripted members from.

        Returns:
            Each persona by its name.
        """
        return {m.persona.name: m.persona for ms in self.by_seat.values() for m in ms if m.persona is not None}


def suite_names() -> list[str]:
    """The suites shipped with coplay.

    Returns:
        Their names (``coplay/benchmark/suites/NAME.toml``), sorted.
    """
    folder = resources.files("coplay.benchmark").joinpath("suites")
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml"))


def load_suite(name: str | Path) -> Suite:
    """A shipped suite by name (``eval-v1``), or a suite TOML file of the same shape.

    Args:
        name: a name of ``suite_names()``, or the path of a suite file (ending in ``.toml``).

    Returns:
        The ``Suite``, each seat's members by rung. Members' files are not read until a member is made.

    Raises:
        ConfigError: an unknown suite or no such file, a file that cannot be read or is not TOML, a missing
            ``name``, ``version``, ``seed`` or ``trials``, an invalid persona, or a ``[[partners]]`` entry without a
            name, of an unknown kind, with a ladder entry that is not [rung, success, score] for a seat, or lacking
            what its kind needs (a persona, a waypoint's spec, a file for each seat).

    Examples:
        >>> from coplay.benchmark.suite import load_suite
        >>> suite = load_suite("eval-v1")
        >>> suite.name, suite.version, suite.default_trials
        ('eval-v1', 1, 30)
        >>> [(member.name, member.rung) for member in suite.members("tilt_y")[:2]]  # the easiest to play with first
        [('waits-first', 0), ('drifting-aim', 1)]
    """
    if str(name).endswith(".toml"):
        path = Path(name)
        if not path.is_file():
            raise ConfigError(f"suite file {path} does not exist")
    else:
        if name not in suite_names():
            raise ConfigError(f"unknown suite {name!r}; known: {', '.join(suite_names())}")
        path = Path(str(resources.files("coplay.benchmark").joinpath("suites", f"{name}.toml")))
    data = read_text(path, "suite", tomllib.loads, corrupt=(tomllib.TOMLDecodeError,), problem="not valid TOML",
                     error=ConfigError)  # fmt: skip
    return _suite(data, path)


def _suite(data: dict[str, Any], path: Path) -> Suite:
    where = f"suite {path.name}"
    try:
        name, version, seed, trials = data["name"], data["version"], data["seed"], data["trials"]
    except KeyError as missing:
        raise ConfigError(f"{where}: missing {missing}") from None
    try:
        personas = {name: persona_from_table(name, traits) for name, traits in data.get("personas", {}).items()}
    except ConfigError as error:
        raise ConfigError(f"{where}: {error}") from None
    by_seat: dict[str, list[Member]] = {seat: [] for seat in SEATS}
    for entry in data.get("partners", []):
        for member in _members(entry, personas, path.parent, where):
            by_seat[member.seat].append(member)
    return Suite(
        name=name,
        version=version,
        description=data.get("description", ""),
        seed=seed,
        default_trials=trials,
        by_seat={seat: tuple(sorted(ms, key=lambda m: m.rung)) for seat, ms in by_seat.items()},
    )


def _members(entry: dict[str, Any], personas: dict[str, Persona], folder: Path, where: str) -> list[Member]:
    """The suite members of one ``[[partners]]`` entry: one per seat it fills."""
    name, kind = entry.get("name"), entry.get("kind")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{where}: a [[partners]] entry has no name")
    if kind not in KINDS:
        raise ConfigError(f"{where}: partner {name!r} has kind {kind!r}; the kinds are {list(KINDS)}")
    # A partner not yet measured (no ladder) fills both seats, unranked: tools/build_eval_v1.py ranks it.
    ladder = entry.get("ladder") or {seat: [-1, math.nan, math.nan] for seat in SEATS}
    members = []
    for seat, place in ladder.items():
        check_seat(seat)
        if not (isinstance(place, list) and len(place) == 3):
            raise ConfigError(f"{where}: partner {name!r}: ladder.{seat} must be [rung, success, score], got {place!r}")
        rung, success, score = place
        common = dict(name=name, kind=kind, seat=seat, description=entry.get("description", ""), rung=rung,
                      expert_success=success, expert_score=score)  # fmt: skip
        if kind in SCRIPTED:
            persona = personas.get(entry.get("persona", name))
            if persona is None:
                raise ConfigError(f"{where}: partner {name!r} names no persona of the suite's [personas]")
            members.append(Member(**common, persona=persona))
        elif kind == "waypoint":
            if not isinstance(entry.get("spec"), str):
                raise ConfigError(
                    f"{where}: waypoint partner {name!r} needs spec, a partner spec such as waypoint:noise=1"
                )
            members.append(Member(**common, spec=entry["spec"]))
        else:
            file = entry.get("file", {}).get(seat)
            if not file:
                raise ConfigError(f"{where}: partner {name!r} has no file for {seat}")
            members.append(Member(**common, file=folder / file))
    return members
