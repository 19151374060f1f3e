"""Partners by name, as the command line gives them: ``KIND[:key=value,...]``."""

from __future__ import annotations

from collections.abc import Callable

from coplay.config import MazeConfig
from partners.base import Partner, Random, Zero
from partners.waypoint import WaypointController


def _parse_options(text: str, spec: str) -> dict[str, str]:
    options = {}
    for item in filter(None, text.split(",")):
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"partner {spec!r}: options are key=value, got {item!r}")
        options[key.strip()] = value.strip()
    return options


def _number(options: dict[str, str], key: str, kind: type, spec: str) -> float | int | None:
    if key not in options:
        return None
    try:
        return kind(options.pop(key))
    except ValueError:
        raise ValueError(f"partner {spec!r}: {key} must be a {kind.__name__}") from None


def _zero(options: dict[str, str], config: MazeConfig, spec: str) -> Partner:
    return Zero()


def _random(options: dict[str, str], config: MazeConfig, spec: str) -> Partner:
    return Random(seed=_number(options, "seed", int, spec))


def _waypoint(options: dict[str, str], config: MazeConfig, spec: str) -> Partner:
    noise = _number(options, "noise", float, spec) or 0.0
    return WaypointController(config, noise=noise, seed=_number(options, "seed", int, spec))


KINDS: dict[str, Callable[[dict[str, str], MazeConfig, str], Partner]] = {
    "zero": _zero,
    "random": _random,
    "waypoint": _waypoint,
}


def make_partner(spec: str, config: MazeConfig | None = None) -> Partner:
    """A partner from a spec such as ``waypoint``, ``waypoint:noise=0.1`` or ``random:seed=3``."""
    kind, _, rest = spec.partition(":")
    try:
        build = KINDS[kind.strip()]
    except KeyError:
        raise ValueError(f"unknown partner kind {kind!r} in {spec!r}; known: {', '.join(KINDS)}") from None
    options = _parse_options(rest, spec)
    partner = build(options, config or MazeConfig(), spec)
    if options:
        raise ValueError(f"partner {spec!r}: unknown option(s) {sorted(options)}")
    return partner
