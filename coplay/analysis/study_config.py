"""A study's config (TOML): who the participants are, which protocol each part runs, what is compared.

Shipped configs are in ``coplay/analysis/studies/``: ``paper`` (the paper's
whole study) and ``small`` (the same parts, a few trials each, for CI and a
first look). ``coplay study --show-config NAME`` prints one to copy. Every
part is optional; a protocol is a shipped protocol's name or a TOML file's
path, relative to the config's folder. A participant is a persona's name
(``S1``, played as ``scripted:S1``) or ``NAME=SPEC`` for any partner spec.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from coplay.analysis.shipped import shipped
from coplay.core.config import MAZE_NAMES
from coplay.core.errors import ConfigError
from coplay.core.files import read_text
from coplay.core.seeding import derive_seed
from coplay.env import SEATS

# Each training part: its config table, the agent name (None: the participant's name), the folder.
TRAINING_PARTS = {
    "pilot": ("pilot", "pilot"),
    "pilot_group": (None, "pilot-group"),
    "expert": ("expert", "expert-agent"),
    "pretrained": ("pretrained", "pretrain"),
    "co_learning": (None, "co-learning"),
}
SINGLE = ("pilot", "expert", "pretrained")  # parts with one participant; the others have a list
TOP_KEYS = {"name", "description", "seed", "seat", "jobs", "compile", "population", "preset", "personas", "sac",
            "learner",
            *TRAINING_PARTS,
            "crossplay", "testdrive"}  # fmt: skip
PART_KEYS = {"protocol", "participant", "participants"}
CROSSPLAY_KEYS = {"agents", "trials", "order", "seed"}
TESTDRIVE_KEYS = {"reference"}


class StudyConfigError(ConfigError):
    """A study config that is missing, not TOML, or not a valid study."""


@dataclass(frozen=True)
class Run:
    """One training run of the study: ``agent`` is the name its agent goes by in cross-play and test-drive."""

    agent: str
    part: str
    folder: str
    protocol: str  # a name or a resolved path
    partner: str
    seed: int
    start_from: str | None = None  # the agent whose checkpoint it starts from


@dataclass(frozen=True)
class StudyConfig:
    name: str
    runs: tuple[Run, ...]
    participants: dict[str, str]  # co-learning participants: name -> spec (cross-play partners)
    seed: int = 0
    seat: str = "tilt_x"
    jobs: int = 0
    compile: bool = True
    population: bool = False  # a part's runs (pilot group, co-learning) in lockstep, their updates in one learner
    preset: str = "paper"
    sac: dict[str, Any] = field(default_factory=dict)
    learner: str = "paper"  # the named learner (trainers.config.LEARNERS) of every run not started from an agent
    crossplay: dict[str, Any] | None = None
    testdrive: dict[str, Any] | None = None
    description: str = ""
    source: str = ""
    text: str = ""

    def agents(self) -> list[str]:
        return [run.agent for run in self.runs]

    def run(self, agent: str) -> Run:
        return next(run for run in self.runs if run.agent == agent)


def config_path(name_or_path: str | Path) -> Path:
    if str(name_or_path) in shipped():
        return Path(str(resources.files("coplay.analysis") / "studies" / f"{name_or_path}.toml"))
    path = Path(name_or_path)
    if not path.exists():
        raise StudyConfigError(f"{path}: no such study config (shipped: {', '.join(shipped())})")
    return path


def study_config_text(name_or_path: str | Path) -> str:
    """The TOML text of a shipped study config or a file; StudyConfigError if it cannot be read."""
    return read_text(config_path(name_or_path), "study config", str, error=StudyConfigError)


def load_study_config(name_or_path: str | Path) -> StudyConfig:
    path = config_path(name_or_path)
    text = study_config_text(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise StudyConfigError(f"{path}: not valid TOML: {error}") from None
    return parse_study_config(data, str(path), text, base=path.parent)


PERSONA_KINDS = ("scripted", "adaptive")  # what a participant named without a spec is


def _participant(item: Any, where: str, adaptive: frozenset[str] = frozenset()) -> tuple[str, str]:
    """(name, partner spec): NAME=SPEC as given; a bare NAME is adaptive:NAME if in ``adaptive``, else scripted."""
    if not isinstance(item, str) or not item:
        raise StudyConfigError(f"{where}: a participant is a persona's name or NAME=SPEC, got {item!r}")
    name, sep, spec = item.partition("=")
    if sep:
        return name, spec
    return item, f"adaptive:{item}" if item in adaptive else f"scripted:{item}"


def _adaptive_names() -> list[str]:
    from partners.adaptive import load_adaptive_personas

    return list(load_adaptive_personas())


def _protocol(value: Any, default: str, where: str, base: Path) -> str:
    from trainers.protocol import load_protocol, names

    value = default if value is None else value
    if not isinstance(value, str):
        raise StudyConfigError(f"{where}: protocol must be a protocol's name or a file, got {value!r}")
    resolved = value if value in names() else str((base / value).resolve())
    load_protocol(resolved)  # a bad protocol fails now, not an hour into the study
    return resolved


def _known(table: Any, keys: set[str], where: str) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise StudyConfigError(f"{where} must be a table")
    unknown = sorted(set(table) - keys)
    if unknown:
        raise StudyConfigError(f"{where}: unknown key(s) {unknown}; it takes {sorted(keys)}")
    return table


def _whole(value: Any, what: str, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise StudyConfigError(f"{what} must be a whole number from {low:,} to {high:,}, got {value!r}")
    return value


def _sac(table: Any, learner: Any, where: str) -> dict[str, Any]:
    """The learner and the [sac] table, checked as a ``SACConfig`` now rather than in a training run an hour in."""
    from trainers.config import LEARNERS, named_config

    if not isinstance(learner, str) or learner not in LEARNERS:
        raise StudyConfigError(f"{where}: learner must be one of {sorted(LEARNERS)}, got {learner!r}")
    if not isinstance(table, dict):
        raise StudyConfigError(f"{where} must be a table of SAC hyperparameters")
    try:
        named_config(learner, table)
    except (TypeError, ValueError) as error:
        raise StudyConfigError(f"{where}: {error}") from None
    return dict(table)


def parse_study_config(
    data: dict[str, Any], source: str = "<study>", text: str = "", *, base: Path | None = None
) -> StudyConfig:

    _known(data, TOP_KEYS, source)
    base = base or Path.cwd()
    seed = _whole(data.get("seed", 0), f"{source}: seed", 0, 2**32 - 1)
    seat = data.get("seat", SEATS[0])
    if seat not in SEATS:
        raise StudyConfigError(f"{source}: seat must be one of {SEATS}, got {seat!r}")
    jobs = _whole(data.get("jobs", 0), f"{source}: jobs (0: one per core)", 0, 1024)
    preset = data.get("preset", "paper")
    if preset not in MAZE_NAMES:
        raise StudyConfigError(f"{source}: preset must be one of {list(MAZE_NAMES)}, got {preset!r}")
    if not isinstance(data.get("compile", True), bool):
        raise StudyConfigError(f"{source}: compile must be true or false, got {data['compile']!r}")
    if not isinstance(data.get("population", False), bool):
        raise StudyConfigError(f"{source}: population must be true or false, got {data['population']!r}")
    learner = data.get("learner", "paper")
    sac = _sac(data.get("sac", {}), learner, f"{source} [sac]")
    kind = data.get("personas", "scripted")
    if kind not in PERSONA_KINDS:
        raise StudyConfigError(f"{source}: personas must be one of {PERSONA_KINDS}, got {kind!r}")
    adaptive = frozenset(_adaptive_names()) if kind == "adaptive" else frozenset()
    runs: list[Run] = []
    participants: dict[str, str] = {}
    for part, (agent_name, folder) in TRAINING_PARTS.items():
        if part not in data:
            continue
        where = f"{source} [{part}]"
        table = _known(data[part], PART_KEYS, where)
        protocol = _protocol(table.get("protocol"), folder, where, base)
        if part in SINGLE:
            people = [_participant(table.get("participant", "expert"), where, adaptive)]
        else:
            raw = table.get("participants")
            if not isinstance(raw, list) or not raw:
                raise StudyConfigError(f"{where}: participants must be a non-empty list")
            people = [_participant(item, where, adaptive) for item in raw]
        for person, spec in people:
            agent = agent_name or person
            if agent in {r.agent for r in runs}:
                raise StudyConfigError(f"{where}: two agents are named {agent!r}; rename a participant (NAME=SPEC)")
            run_seed = derive_seed(seed, len(runs)) % 2**31
            start = "pretrained" if part == "co_learning" else None
            run_folder = folder if agent_name else f"{folder}/{person}"
            runs.append(Run(agent, part, run_folder, protocol, spec, run_seed, start))
            if part == "co_learning":
                participants[person] = spec
    if "co_learning" in data and "pretrained" not in data:
        raise StudyConfigError(f"{source}: co_learning starts from the pre-trained agent: add a [pretrained] part")
    if not runs:
        raise StudyConfigError(f"{source}: a study needs at least one training part ({', '.join(TRAINING_PARTS)})")
    agents = {r.agent for r in runs}
    crossplay = testdrive = None
    if "crossplay" in data:
        where = f"{source} [crossplay]"
        crossplay = {"trials": 10, "order": "random", "seed": seed, **_known(data["crossplay"], CROSSPLAY_KEYS,
                     where)}  # fmt: skip
        _whole(crossplay["trials"], f"{where}: trials", 1, 100_000)
        _whole(crossplay["seed"], f"{where}: seed", 0, 2**32 - 1)
        from coplay.analysis.crossplay import ORDERS

        if crossplay["order"] not in ORDERS:
            raise StudyConfigError(f"{where}: order must be one of {ORDERS}, got {crossplay['order']!r}")
        listed = crossplay.get("agents", [])
        if not isinstance(listed, list) or not all(isinstance(a, str) for a in listed):
            raise StudyConfigError(f"{where}: agents must be a list of the study's agents {sorted(agents)}")
        missing = sorted(set(listed) - agents)
        if not listed or missing or not participants:
            raise StudyConfigError(
                f"{source} [crossplay]: agents must name the study's agents {sorted(agents)} "
                f"(missing: {missing}), and the co-learning participants play them"
            )
    if "testdrive" in data:
        testdrive = _known(data["testdrive"], TESTDRIVE_KEYS, f"{source} [testdrive]")
        if testdrive.get("reference") not in agents | {None}:
            raise StudyConfigError(f"{source} [testdrive]: reference must be one of the agents {sorted(agents)}")
    return StudyConfig(
        name=str(data.get("name", Path(source).stem)), runs=tuple(runs), participants=participants, seed=seed,
        seat=seat, jobs=jobs, compile=data.get("compile", True), population=data.get("population", False),
        preset=preset, sac=sac, learner=learner, crossplay=crossplay,
        testdrive=testdrive, description=str(data.get("description", "")), source=source, text=text,
    )  # fmt: skip
