"""ScriptedHuman: a model of a person steering one axis through the handheld tray.

The person sees the ball late (reaction delay), aims imprecisely (a drifting
offset on where they want the ball), chooses a tilt with the waypoint strategy,
over- or under-steering it, and holds their handheld tray at that angle with a
tremor. The handheld angle is the intent; the tray follows it through the
paper's P-law ``a = clip(k_p (intent - angle), -1, 1)``, as in the lab.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections import deque
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from coplay.core.config import MazeConfig
from coplay.core.errors import ConfigError
from coplay.core.files import read_text
from coplay.env import check_seat
from coplay.play.partner import PartnerDescription, StepInfo
from partners.base import PartnerBase
from partners.waypoint import AXIS, STRATEGIES, WaypointGains, p_law, target_tilt

AIM_DRIFT_TIME = 2.0  # s, time scale of the drift in where a person aims


@dataclass(frozen=True)
class Persona:
    """Human traits, in SI units; see partners/personas.toml for what each means.

    Args:
        name: the persona's name, as ``PERSONAS`` and the ``scripted:NAME`` partner spec know it.
        reaction_delay: s from seeing the ball to moving the hand, in [0, 2] (people: 0.15 to 0.4).
        motor_noise: rad, >= 0: hand tremor, the spread of white noise on the handheld angle, each frame.
        target_noise: m, >= 0: imprecision of where they aim, the spread of an offset that drifts on a 2 s time
            scale.
        steer: >= 0, scales the tilt they choose: > 1 oversteers, < 1 understeers.
        anticipation: >= 0, how much of the ball's own velocity they heed (1: the full strategy; < 1 brakes
            late).
        gain: > 0, k_p of the P-law; None takes the maze's ``MazeConfig.human_gain``.
        strategy: how they play, a key of ``partners.waypoint.STRATEGIES`` (``steady``, ``cautious``, ``hasty``,
            ``wide``, ``stop-first``, ``carry``).
        waits_for: m/s, in [0, 1): they hold the tray level until the ball moves faster than this, waiting for
            the partner to start (0: they start at once).
        description: a line about the persona, for people.

    Raises:
        ConfigError: a trait out of its range, or an unknown strategy.
    """

    name: str
    reaction_delay: float = 0.25
    motor_noise: float = 0.01
    target_noise: float = 0.01
    steer: float = 1.0
    anticipation: float = 1.0
    gain: float | None = None
    strategy: str = "steady"
    waits_for: float = 0.0
    description: str = ""

    def __post_init__(self) -> None:
        if not 0 <= self.reaction_delay <= 2:
            raise ConfigError(f"persona {self.name!r}: reaction_delay {self.reaction_delay} s is not in [0, 2]")
        for key in ("motor_noise", "target_noise", "steer", "anticipation"):
            if getattr(self, key) < 0:
                raise ConfigError(f"persona {self.name!r}: {key} must be >= 0")
        if self.gain is not None and self.gain <= 0:
            raise ConfigError(f"persona {self.name!r}: gain must be positive")
        if self.strategy not in STRATEGIES:
            known = ", ".join(STRATEGIES)
            raise ConfigError(f"persona {self.name!r}: unknown strategy {self.strategy!r}; known: {known}")
        if not 0 <= self.waits_for < 1:
            raise ConfigError(f"persona {self.name!r}: waits_for {self.waits_for} m/s is not in [0, 1)")


def read_persona_table(path: str | Path | None, shipped: str, what: str = "persona table") -> dict[str, Any]:
    """The TOML table at ``path``, or the one shipped in ``partners/`` as ``shipped``; ConfigError if not TOML."""
    if path:
        return read_text(Path(path), what, tomllib.loads, corrupt=(tomllib.TOMLDecodeError,), problem="not valid TOML",
                         error=ConfigError)  # fmt: skip
    return tomllib.loads(resources.files("partners").joinpath(shipped).read_text())


def load_personas(path: str | Path | None = None) -> dict[str, Persona]:
    """The persona table: the one shipped with coplay, or a TOML file of the same shape.

    Args:
        path: a TOML file of the shape of ``partners/personas.toml`` (a table per persona, its traits as keys);
            None (or empty) reads the shipped one.

    Returns:
        Each persona by its name, in the file's order.

    Raises:
        ConfigError: a file that cannot be read (missing, a folder, not text, empty) or is not valid TOML, or a
            persona with a trait that is not one of ``Persona``'s or out of its range.
    """
    table = read_persona_table(path, "personas.toml")
    return {name: persona_from_table(name, values) for name, values in table.items()}


def persona_from_table(name: str, values: dict[str, object]) -> Persona:
    """The persona ``name`` of a table's entry; ConfigError naming a trait that is not one."""
    unknown = set(values) - {f.name for f in dataclasses.fields(Persona)}
    if unknown:
        raise ConfigError(f"persona {name!r}: unknown trait(s) {sorted(unknown)}")
    return Persona(name=name, **values)  # type: ignore[arg-type]


PERSONAS = load_personas()


@dataclass(frozen=True)
class PersonaPlay:
    """What a persona's traits come to in a maze's control frames (``persona_play``).

    Attributes:
        gain: k_p of the P-law: the persona's own, else the maze's ``human_gain``.
        gains: the strategy's gains (``STRATEGIES[persona.strategy]``).
        decay: the aim's drift kept from one frame to the next.
        spread: the drift's step, for a spread of ``target_noise``.
        late: whole frames of reaction delay.
        blend: the rest of the delay, a share of a frame: how far back toward the older frame a person sees.
    """

    gain: float
    gains: WaypointGains
    decay: float
    spread: float
    late: int
    blend: float


def persona_play(persona: Persona, config: MazeConfig) -> PersonaPlay:
    """The numbers ``persona`` plays by in ``config``'s frames: one person (``ScriptedHuman``) or N of them
    (``partners.scripted_batch.ScriptedForAll``)."""
    decay = math.exp(-config.frame_duration / AIM_DRIFT_TIME)
    frames_late = persona.reaction_delay / config.frame_duration
    return PersonaPlay(
        gain=persona.gain if persona.gain is not None else config.human_gain,
        gains=STRATEGIES[persona.strategy],
        decay=decay,
        spread=persona.target_noise * math.sqrt(1 - decay**2),
        late=int(frames_late),
        blend=frames_late - int(frames_late),
    )


def between(newer: Any, older: Any, blend: Any) -> Any:
    """What a person perceives between two frames seen, ``blend`` of the way back to the older (floats, arrays)."""
    return (1 - blend) * newer + blend * older


def drifted(aim: tuple[Any, Any], decay: float, spread: Any, drift_x: Any, drift_y: Any) -> tuple[Any, Any]:
    """The aim's next offset (m): an Ornstein-Uhlenbeck step, each axis decayed and pushed by its draw."""
    return decay * aim[0] + spread * drift_x, decay * aim[1] + spread * drift_y


def moving(x_dot: Any, y_dot: Any, waits_for: float) -> Any:
    """The ball moves faster than ``waits_for`` (m/s): a waiting person starts to play (floats, or arrays)."""
    return x_dot * x_dot + y_dot * y_dot > waits_for * waits_for


class ScriptedHuman(PartnerBase):
    """A persona in either seat. ``persona``: a name from ``PERSONAS`` or a ``Persona``.

    Args:
        persona: a name from ``PERSONAS`` (``expert``, ``intermediate``, ``novice``, ``S1``..``S10``,
            ``P1``..``P7``) or a ``Persona``.
        seed: seeds its noise (tremor and aim) until a ``reset`` gives another seed; None draws fresh entropy.
        config: the maze it plays (default ``MazeConfig()``): its frame duration, trial length and, unless the
            persona has its own gain, the P-law's ``human_gain``.

    Raises:
        ConfigError: a persona name that is not in ``PERSONAS`` (the message lists the known ones).
    """

    def __init__(
        self, persona: str | Persona = "expert", *, seed: int | None = None, config: MazeConfig | None = None
    ) -> None:
        if isinstance(persona, str):
            try:
                persona = PERSONAS[persona]
            except KeyError:
                raise ConfigError(f"unknown persona {persona!r}; known: {', '.join(PERSONAS)}") from None
        self.name = persona.name
        self.config = config or MazeConfig()
        self._seen: deque[list[float]] = deque(maxlen=2)
        self._take(persona)
        self._rng = np.random.default_rng(seed)
        self.seat = "tilt_y"
        self._angle = AXIS[self.seat].angle
        self.pace = 1.0  # the strategy's pace on this axis; an adaptive person changes it to suit the partner
        self._noise: list[list[float]] = []
        self._aim = (0.0, 0.0)
        self._intent: float | None = None
        self._waiting = persona.waits_for > 0

    def _take(self, persona: Persona) -> None:
        """Play with ``persona``'s traits from now on (a person whose traits change with practice calls it)."""
        self.persona = persona
        play = persona_play(persona, self.config)
        self.gain, self.gains, self._decay, self._spread = play.gain, play.gains, play.decay, play.spread
        self._late, self._blend = play.late, play.blend
        if self._seen.maxlen != self._late + 2:
            self._seen = deque(self._seen, maxlen=self._late + 2)

    def reset(self, seat: str, *, seed: int | None = None) -> None:
        self.seat = check_seat(seat)
        self._angle = AXIS[seat].angle
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._seen.clear()
        self._aim = tuple((self.persona.target_noise * self._rng.standard_normal(2)).tolist())
        self._noise = []
        self._intent = None
        self._waiting = self.persona.waits_for > 0

    def _perceived(self) -> list[float]:
        """The ball (x, y, x_dot, y_dot) as it was reaction_delay ago, between the frames seen.

        Before the trial's first frame the person sees the start. Only the ball
        is perceived late: the tray's own angle enters through the P-law, live.
        """
        seen = self._seen
        newer = seen[max(0, len(seen) - 1 - self._late)]
        older = seen[max(0, len(seen) - 2 - self._late)]
        return [between(newer[k], older[k], self._blend) for k in range(4)]

    def act(self, observation: np.ndarray) -> np.ndarray:
        # Plain Python floats and no per-frame numpy calls: this runs every frame, for tiny vectors.
        p = self.persona
        state = observation.tolist()
        self._seen.append(state)
        if not self._noise:  # a trial's worth of draws at once
            self._noise = self._rng.standard_normal((self.config.max_frames, 3)).tolist()
        tremor, drift_x, drift_y = self._noise.pop()
        self._aim = aim = drifted(self._aim, self._decay, self._spread, drift_x, drift_y)
        perceived = self._perceived()
        if self._waiting and moving(perceived[2], perceived[3], p.waits_for):
            self._waiting = False  # the partner has set the ball moving: now this person plays too
        tilt = 0.0 if self._waiting else target_tilt(perceived, self.seat, self.config, self.gains, aim, p.steer,
                                                     p.anticipation, self.pace)  # fmt: skip
        self._intent = tilt + p.motor_noise * tremor
        self._saw(perceived)
        return np.array([p_law(self._intent, state[self._angle], self.gain)], dtype=np.float32)

    def _saw(self, perceived: list[float]) -> None:
        """This frame's perceived ball (x, y, x_dot, y_dot), for a person who learns from it (``AdaptiveHuman``)."""

    def step_info(self) -> StepInfo:
        return {"intent": self._intent}

    def describe(self) -> PartnerDescription:
        return {
            "kind": "scripted",
            "name": self.name,
            "params": {**dataclasses.asdict(self.persona), "gain": self.gain},
        }
