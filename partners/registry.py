"""Partners by name, as the command line gives them (the text below is `coplay play --help`'s too).

Partners, for --tilt-x and --tilt-y:
  zero                    holds its axis still
  random                  uniform random actions
  waypoint[:noise=X]      the scripted strategy with action noise, no human traits
  scripted:PERSONA        a scripted human: expert, intermediate, novice, S1..S10, P1..P7
  personas:NAMES|all      a persona drawn anew each trial from NAMES (comma-separated) or from all of them
  adaptive:PERSONA        a scripted human who learns with practice and adapts to the partner: P1..P7;
                          adaptive:P1:from=FILE as a run left them (its partner-SEAT.json)
  replay:DIR[:open-loop]  that seat of a recording, closed-loop (default) or open-loop
  proxy:FILE              a human proxy saved by `coplay fit-proxy`
  learned:FILE            a trained SAC agent (agent-SEAT.pt from `coplay train`), frozen
Every partner is seeded afresh for each trial from the session's --seed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

from coplay.core.config import MazeConfig
from coplay.core.errors import ConfigError
from coplay.core.files import read_text
from partners.base import Partner, Random, Zero
from partners.waypoint import WaypointController


def _options(text: str, spec: str, allowed: dict[str, type]) -> dict[str, object]:
    options: dict[str, object] = {}
    for item in filter(None, text.split(",")):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"partner {spec!r}: options are key=value, got {item!r}")
        if key not in allowed:
            raise ConfigError(f"partner {spec!r}: unknown option(s) {[key]}; it takes {sorted(allowed) or 'none'}")
        try:
            options[key] = allowed[key](value.strip())
        except ValueError:
            raise ConfigError(f"partner {spec!r}: {key} must be a {allowed[key].__name__}") from None
    return options


def _zero(arg: str, seat: str, config: MazeConfig, spec: str) -> Partner:
    _options(arg, spec, {})
    return Zero()


def _random(arg: str, seat: str, config: MazeConfig, spec: str) -> Partner:
    _options(arg, spec, {})
    return Random()


def _waypoint(arg: str, seat: str, config: MazeConfig, spec: str) -> Partner:
    noise = _options(arg, spec, {"noise": float}).get("noise", 0.0)
    if not (isinstance(noise, float) and math.isfinite(noise) and noise >= 0):
        raise ConfigError(f"partner {spec!r}: noise is the action noise's spread, a finite number >= 0, got {noise}")
    return WaypointController(config, noise=noise)


def _scripted(arg: str, seat: str, config: MazeConfig, spec: str) -> Partner:
    from partners.scripted import PERSONAS, ScriptedHuman

    if not arg:
        raise ConfigError(f"partner {spec!r}: name a persona, as in scripted:expert")
    if arg not in PERSONAS:
        raise ConfigError(f"partner {spec!r}: unknown persona {arg!r}; known: {', '.join(PERSONAS)}")
    return ScriptedHuman(arg, config=config)


def _personas(arg: str, seat: str, config: MazeConfig, spec: str) -> Partner:
    from partners.persona_draw import PersonaDraw
    from partners.scripted import PERSONAS

    names = list(PERSONAS) if arg == "all" else [name.strip() for name in arg.split(",") if name.strip()]
    if not names:
        raise ConfigError(f"partner {spec!r}: name the personas to draw from, as in personas:S1,S2 or personas:all")
    return PersonaDraw(names, config=config)  # ScriptedHuman names an unknown persona and the known ones


def _adaptive(arg: str, seat: str, config: MazeConfig, spec: str) -> Partner:
    import json

    from partners.adaptive import make_adaptive

    name, _, rest = arg.partition(":")
    person = make_adaptive(name, config=config)
    if rest:  # NAME:from=FILE: the person as a run left them (partner-SEAT.json, written by coplay train)
        key, _, path = rest.partition("=")
        if key != "from" or not path:
            raise ConfigError(f"partner {spec!r}: give adaptive:NAME or adaptive:NAME:from=FILE")
        saved = read_text(Path(path), "learnt person's file (partner-SEAT.json)", json.loads,
                          corrupt=(json.JSONDecodeError,), error=ConfigError)  # fmt: skip
        if not isinstance(saved, dict) or saved.get("name") != name or "learnt" not in saved:
            raise ConfigError(f"partner {spec!r}: {path} is not what adaptive persona {name} learnt")
        person.load_learnt_state(saved["learnt"])
    return person


def _replay(arg: str, seat: str, config: MazeConfig, spec: str) -> Partner:
    from partners.replay import MODES, ReplayPartner

    path, mode = arg, "closed-loop"
    head, _, tail = arg.rpartition(":")
    if head and tail in MODES:
        path, mode = head, tail
    if not path:
        raise ConfigError(f"partner {spec!r}: give the recording's folder, as in replay:DIR[:open-loop]")
    return ReplayPartner(path, seat, mode)


def _proxy(arg: str, seat: str, config: MazeConfig, spec: str) -> Partner:
    from partners.proxy import ProxyPartner

    if not arg:
        raise ConfigError(f"partner {spec!r}: give the proxy file, as in proxy:FILE")
    proxy = ProxyPartner.load(arg)
    if proxy.trained_seat != seat:
        raise ConfigError(f"partner {spec!r} was cloned from {proxy.trained_seat}; it cannot fill {seat}")
    return proxy


def _learned(arg: str, seat: str, config: MazeConfig, spec: str) -> Partner:
    from partners.learned import LearnedPartner

    if not arg:
        raise ConfigError(f"partner {spec!r}: give the checkpoint, as in learned:runs/pilot/agent-tilt_x.pt")
    partner = LearnedPartner(arg)
    if partner.seat != seat:
        raise ConfigError(f"partner {spec!r} is an agent for {partner.seat}; it cannot fill {seat}")
    return partner


KINDS: dict[str, Callable[[str, str, MazeConfig, str], Partner]] = {
    "zero": _zero,
    "random": _random,
    "waypoint": _waypoint,
    "scripted": _scripted,
    "personas": _personas,
    "adaptive": _adaptive,
    "replay": _replay,
    "proxy": _proxy,
    "learned": _learned,
}


def make_partner(spec: str, config: MazeConfig | None = None, *, seat: str = "tilt_y") -> Partner:
    """A partner from a spec such as ``scripted:expert``, ``replay:runs/s1:open-loop`` or ``waypoint:noise=0.1``.

    Args:
        spec: ``KIND:ARGUMENTS``; the kinds are ``KINDS``' keys (docs/partners.md lists each one's arguments).
        config: the maze the partner plays (default ``MazeConfig()``): a scripted person's gains and noise, a
            replay's checks, read it.
        seat: the seat it will fill; a replay replays that seat of its recording.

    Returns:
        A ``Partner`` (``reset``, ``act``, ``observe``, ``describe``).

    Raises:
        ConfigError: a spec that names no partner (the message lists the kinds) or bad arguments.
        FileError: a file it names that cannot be used (missing, corrupt, of another format).

    Examples:
        >>> import numpy as np
        >>> from partners import make_partner
        >>> expert = make_partner("scripted:expert", seat="tilt_y")
        >>> expert.name
        'expert'
        >>> expert.reset("tilt_y", seed=0)
        >>> expert.act(np.zeros(8, np.float32)).shape  # one rate command for its axis, in [-1, 1]
        (1,)
    """
    kind, _, rest = spec.partition(":")
    try:
        build = KINDS[kind.strip()]
    except KeyError:
        raise ConfigError(f"unknown partner kind {kind!r} in {spec!r}; known: {', '.join(KINDS)}") from None
    return build(rest, seat, config or MazeConfig(), spec)
