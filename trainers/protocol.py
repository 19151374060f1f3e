"""Experiment protocols as data: TOML files of steps (train, offline, test), shipped in trainers/protocols/.

A protocol names its buffer size, where the agent starts (``untrained`` or
a ``checkpoint`` given with --from), an optional default partner, and a list
of steps played ``repeat`` times:

- ``train``: whole trials with the agent learning, ``trials = N`` or until at
  least ``frames = N`` frames; after each trial, ``updates_per_frame`` updates
  per frame it had plus ``updates_per_trial``; ``rest = true`` pauses after
  the step (a lab session waits for the operator).
- ``offline``: ``updates = N`` gradient updates on the buffer, no play.
- ``test``: ``trials = N`` with the frozen agent's mean action, nothing
  stored; ``agent = SPEC`` puts that partner in the agent's seat instead.

Copy one (``coplay train --show-protocol NAME``), change numbers, and give
its path to ``--protocol``.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from coplay.core.errors import ConfigError
from coplay.core.files import read_text

STARTS = ("untrained", "checkpoint")
STEP_KEYS = {
    "train": {"kind", "trials", "frames", "updates_per_frame", "updates_per_trial", "rest"},
    "offline": {"kind", "updates"},
    "test": {"kind", "trials", "agent"},
}
TOP_KEYS = {"name", "description", "start", "partner", "buffer_size", "repeat", "steps", "sac", "learner"}


class ProtocolError(ConfigError):
    """A protocol file that is missing, not TOML, or not a valid protocol."""


@dataclass(frozen=True)
class Step:
    """One step of a protocol, as its ``[[steps]]`` table gives it (the module's docstring says what each does).

    Attributes:
        kind: ``"train"``, ``"offline"`` or ``"test"``.
        trials: a train step's trials (or 0, when it counts frames), or a test step's trials (> 0).
        frames: a train step plays whole trials until at least this many frames (or 0, when it counts trials).
        updates: an offline step's gradient updates on the buffer (> 0).
        updates_per_frame: a train step's updates after each trial, per frame the trial had.
        updates_per_trial: a train step's updates after each trial, besides those per frame.
        rest: a train step pauses after it (a lab session waits for the operator).
        agent: a test step's partner spec for the agent's seat instead of the agent (None: the agent).
    """

    kind: str
    trials: int = 0
    frames: int = 0
    updates: int = 0
    updates_per_frame: int = 0
    updates_per_trial: int = 0
    rest: bool = False
    agent: str | None = None


@dataclass(frozen=True)
class Protocol:
    """A training protocol, as ``load_protocol`` reads it from TOML.

    Attributes:
        name: the protocol's name.
        steps: its steps, in order.
        description: a paragraph about it, for people.
        start: where the agent starts: ``"untrained"``, or ``"checkpoint"`` (a trained agent given with --from).
        partner: the other seat's partner spec when the command gives none (None: ``coplay train`` falls back to
            ``scripted:expert``).
        buffer_size: the replay buffer's capacity in transitions, >= 0; 0 keeps every one.
        repeat: how many times the steps run, >= 1.
        sac: ``SACConfig`` fields set over the named learner (the ``[sac]`` table).
        learner: the named learner (``trainers.config.LEARNERS``) a new learner starts as; ``sac`` goes over it.
        source: where it was read from: ``coplay:NAME`` for a shipped one, else the file's path.
        text: the TOML it was read from: saved with a run so that it can be resumed.
    """

    name: str
    steps: tuple[Step, ...]
    description: str = ""
    start: str = "untrained"
    partner: str | None = None
    buffer_size: int = 0
    repeat: int = 1
    sac: dict[str, Any] = field(default_factory=dict)
    learner: str = "paper"
    source: str = ""
    text: str = ""

    def schedule(self) -> list[Step]:
        """Every step in the order it runs (the steps, ``repeat`` times)."""
        return list(self.steps) * self.repeat


def names() -> list[str]:
    """The protocols shipped with coplay."""
    folder = resources.files("trainers") / "protocols"
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml"))


def protocol_text(name_or_path: str | Path) -> tuple[str, str]:
    """(TOML text, where it came from) for a shipped protocol's name or a file's path."""
    text_name = str(name_or_path)
    if text_name in names():
        source = resources.files("trainers") / "protocols" / f"{text_name}.toml"
        return source.read_text(), f"coplay:{text_name}"
    path = Path(name_or_path)
    if not path.exists():
        raise ProtocolError(f"no protocol {text_name!r}: not one of {names()} and no such file")
    return read_text(path, "protocol", str, error=ProtocolError), str(path)


def load_protocol(name_or_path: str | Path) -> Protocol:
    """A protocol: a shipped one by name (``names()``: ``pilot``, ``co-learning``, ``benchmark``, ...) or a TOML file.

    Args:
        name_or_path: the shipped protocol's name, or the path of a protocol TOML file.

    Returns:
        The checked ``Protocol``, with the TOML it was read from (a run saves it, to resume).

    Raises:
        ProtocolError: no such protocol or file, a file that is not valid TOML, or a protocol that does not check.
    """
    text, source = protocol_text(name_or_path)
    return parse_protocol(parse_toml(text, source), source, text)


def parse_toml(text: str, source: str) -> dict[str, Any]:
    """A protocol's TOML as data; ProtocolError naming ``source`` if it is not TOML."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ProtocolError(f"{source}: not valid TOML: {error}") from None


def _count(where: str, key: str, value: Any, *, minimum: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ProtocolError(f"{where}: {key} must be an integer >= {minimum}, got {value!r}")
    return value


def parse_protocol(data: dict[str, Any], source: str = "<protocol>", text: str = "") -> Protocol:
    unknown = sorted(set(data) - TOP_KEYS)
    if unknown:
        raise ProtocolError(f"{source}: unknown key(s) {unknown}; a protocol has {sorted(TOP_KEYS)}")
    if not isinstance(data.get("name"), str) or not data["name"]:
        raise ProtocolError(f"{source}: a protocol needs a name")
    start = data.get("start", "untrained")
    if start not in STARTS:
        raise ProtocolError(f"{source}: start must be one of {STARTS}, got {start!r}")
    raw_steps = data.get("steps")
    if not isinstance(raw_steps, list) or not raw_steps:
        raise ProtocolError(f"{source}: a protocol needs at least one [[steps]] table")
    steps = tuple(_step(raw, f"{source}, step {i + 1}") for i, raw in enumerate(raw_steps))
    sac = data.get("sac", {})
    if not isinstance(sac, dict):
        raise ProtocolError(f"{source}: [sac] must be a table of SAC hyperparameters")
    learner = data.get("learner", "paper")
    _check_sac(sac, learner, source)
    partner = data.get("partner")
    if partner is not None and not isinstance(partner, str):
        raise ProtocolError(f"{source}: partner must be a partner spec such as 'scripted:expert'")
    return Protocol(
        name=data["name"],
        steps=steps,
        description=str(data.get("description", "")),
        start=start,
        partner=partner,
        buffer_size=_count(source, "buffer_size", data.get("buffer_size", 0)),
        repeat=_count(source, "repeat", data.get("repeat", 1), minimum=1),
        sac=dict(sac),
        learner=learner,
        source=source,
        text=text,
    )


def _check_sac(sac: dict[str, Any], learner: Any, source: str) -> None:
    """The named learner with the [sac] table over it makes a valid ``SACConfig`` (as a run builds it)."""
    from trainers.config import LEARNERS, named_config

    if not isinstance(learner, str) or learner not in LEARNERS:
        raise ProtocolError(f"{source}: learner must be one of {sorted(LEARNERS)}, got {learner!r}")
    try:
        named_config(learner, sac)
    except (TypeError, ValueError) as error:
        raise ProtocolError(f"{source} [sac]: {error}") from None


def _step(raw: Any, where: str) -> Step:
    if not isinstance(raw, dict) or raw.get("kind") not in STEP_KEYS:
        kind = raw.get("kind") if isinstance(raw, dict) else raw
        raise ProtocolError(f"{where}: kind must be one of {sorted(STEP_KEYS)}, got {kind!r}")
    kind = raw["kind"]
    unknown = sorted(set(raw) - STEP_KEYS[kind])
    if unknown:
        raise ProtocolError(f"{where}: a {kind} step does not take {unknown}; it takes {sorted(STEP_KEYS[kind])}")
    counts = {k: _count(where, k, v) for k, v in raw.items() if k not in ("kind", "rest", "agent")}
    if kind == "train" and (bool(counts.get("trials")) == bool(counts.get("frames"))):
        raise ProtocolError(f"{where}: a train step gives exactly one of trials or frames (> 0)")
    if kind == "test" and not counts.get("trials"):
        raise ProtocolError(f"{where}: a test step needs trials > 0")
    if kind == "offline" and not counts.get("updates"):
        raise ProtocolError(f"{where}: an offline step needs updates > 0")
    agent = raw.get("agent")
    if agent is not None and not isinstance(agent, str):
        raise ProtocolError(f"{where}: agent must be a partner spec such as 'scripted:expert'")
    rest = raw.get("rest", False)
    if not isinstance(rest, bool):
        raise ProtocolError(f"{where}: rest must be true or false")
    return Step(kind=kind, agent=agent, rest=rest, **counts)
