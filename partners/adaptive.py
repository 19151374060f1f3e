"""AdaptiveHuman: a scripted person who gets better with practice, tires within a block, and adapts to the partner.

Three processes change the person between trials (never within one, as a person's skill does not jump mid-move):

- **motor learning**: reaction delay, motor noise and aim noise follow the power law of practice,
  ``T(n) = final + (initial - final) (1 + n / scale) ** -rate`` after n trials, from the persona's traits
  (``initial``) to its ``[NAME.practice]`` values (``final``);
- **fatigue** (optional): motor and aim noise grow by ``noise_per_trial`` for each trial since the last rest,
  and a rest (every ``block`` trials, the paper's blocks of ten) recovers it;
- **adaptation to the partner**: the person keeps an estimate of how the partner's axis responds: a gain
  (how fast the partner moves the ball on their axis, against what the person's own strategy would want
  there) and a lag (how late), fitted after each trial to what they saw and blended into the estimate by
  ``rate``. It feeds their choice of tilt through their pace: ``pace = (reference_gain / gain) **
  compensation``, so next to a partner slower than they are used to they hurry their own axis, and next to a
  quicker one they slow down to keep the ball controllable. A person used to one partner (the estimate at
  ``reference_gain``) who meets another therefore starts at the wrong pace and adjusts over trials.

What the person has learnt is its state: ``learnt_state()`` and ``load_learnt_state()``, which a protocol run
checkpoints and resumes with the run.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np

from coplay.core.config import MazeConfig
from coplay.core.errors import ConfigError
from coplay.play.partner import PartnerDescription, Transition
from partners.scripted import Persona, ScriptedHuman, persona_from_table, read_persona_table
from partners.waypoint import AXIS, wanted_velocity

LEARNED = ("reaction_delay", "motor_noise", "target_noise")  # the traits practice improves
PACE_LIMITS = (0.5, 2.0)  # no person hurries or slows their axis beyond these factors of their strategy's pace
MIN_WANTED = 0.02  # m/s: frames where the strategy wants less of the partner's axis say little about the partner


@dataclasses.dataclass(frozen=True)
class Practice:
    """Where practice takes the learned traits, and how fast (the power law of practice)."""

    reaction_delay: float
    motor_noise: float
    target_noise: float
    rate: float = 0.4  # the exponent: Newell and Rosenbloom (1981) found 0.2 to 0.6 across skills
    scale: float = 1.0  # trials: the curve's early part, where most of the gain comes

    def at(self, initial: Persona, trials: int) -> dict[str, float]:
        """The learned traits after ``trials`` trials of practice."""
        factor = (1 + trials / self.scale) ** -self.rate
        return {key: getattr(self, key) + (getattr(initial, key) - getattr(self, key)) * factor for key in LEARNED}


@dataclasses.dataclass(frozen=True)
class Fatigue:
    """Noise that grows with each trial since the last rest; a rest (every ``block`` trials) recovers it."""

    noise_per_trial: float = 0.03
    block: int = 10


@dataclasses.dataclass(frozen=True)
class Adaptation:
    """How the person learns the partner's axis, and how much they change their own pace for it."""

    rate: float = 0.3  # how far one trial's observation moves the estimate
    reference_gain: float = 0.7  # the partner gain at which they keep their strategy's pace: an expert's
    prior_gain: float | None = None  # what they expect of a new partner at first (default: reference_gain)
    compensation: float = 0.5  # 0: ignore the partner; 1: match the pace to the partner's in full
    max_lag: float = 0.8  # s: the longest partner lag they consider


@dataclasses.dataclass(frozen=True)
class Learning:
    """A persona's learning, as the ``[NAME.practice]``, ``[NAME.fatigue]`` and ``[NAME.adaptation]`` tables."""

    practice: Practice | None = None
    fatigue: Fatigue | None = None
    adaptation: Adaptation | None = None

    @classmethod
    def from_tables(cls, name: str, tables: dict[str, Any]) -> Learning:
        parts: dict[str, Any] = {}
        for key, kind in (("practice", Practice), ("fatigue", Fatigue), ("adaptation", Adaptation)):
            if key not in tables:
                continue
            fields = {f.name for f in dataclasses.fields(kind)}
            unknown = set(tables[key]) - fields
            if unknown:
                raise ConfigError(f"persona {name!r}: [{name}.{key}] has unknown key(s) {sorted(unknown)}")
            try:
                parts[key] = kind(**tables[key])
            except TypeError as error:
                raise ConfigError(f"persona {name!r}: [{name}.{key}]: {error}") from None
        learning = cls(**parts)
        learning.check(name)
        return learning

    def check(self, name: str) -> None:
        def bad(what: str) -> ConfigError:
            return ConfigError(f"persona {name!r}: {what}")

        if self.practice is not None:
            p = self.practice
            if not all(math.isfinite(getattr(p, k)) and getattr(p, k) >= 0 for k in LEARNED):
                raise bad("practice values must be finite and >= 0")
            if not (0 < p.rate <= 3 and 0 < p.scale):
                raise bad(f"practice rate {p.rate} must be in (0, 3] and scale {p.scale} positive")
        if self.fatigue is not None and not (self.fatigue.noise_per_trial >= 0 and self.fatigue.block >= 1):
            raise bad("fatigue noise_per_trial must be >= 0 and block >= 1 trial")
        if self.adaptation is not None:
            a = self.adaptation
            if not (0 <= a.rate <= 1 and a.reference_gain > 0 and 0 <= a.compensation <= 2 and a.max_lag >= 0):
                raise bad("adaptation needs rate in [0, 1], reference_gain > 0, compensation in [0, 2], max_lag >= 0")
            if a.prior_gain is not None and not a.prior_gain > 0:
                raise bad("adaptation prior_gain must be positive")


@dataclasses.dataclass(frozen=True)
class Learnt:
    """What a person has learnt after some trials: their practice, their fatigue, and their estimate of the
    partner's axis. One person (``AdaptiveHuman``) holds one; N worlds' people (``AdaptiveForAll``) one each."""

    trials: int = 0  # trials played: the practice so far
    since_rest: int = 0
    partner_gain: float = 1.0
    partner_lag: float = 0.0  # s

    @classmethod
    def fresh(cls, learning: Learning) -> Learnt:
        """Nothing learnt yet: the partner expected at the prior gain (else the reference gain)."""
        adaptation = learning.adaptation
        if adaptation is None:
            return cls()
        prior = adaptation.prior_gain
        return cls(partner_gain=prior if prior is not None else adaptation.reference_gain)

    @classmethod
    def parse(cls, state: dict[str, Any], name: str) -> Learnt:
        """A learnt state as ``as_dict`` wrote it (a checkpoint's), checked."""
        try:
            trials, since_rest = int(state["trials"]), int(state["since_rest"])
            gain, lag = float(state["partner_gain"]), float(state["partner_lag"])
        except (KeyError, TypeError, ValueError) as error:
            raise ConfigError(f"persona {name!r}: not a learnt state: {error!r}") from None
        if trials < 0 or since_rest < 0 or not (math.isfinite(gain) and gain > 0 and math.isfinite(lag) and lag >= 0):
            raise ConfigError(f"persona {name!r}: learnt state out of range: {state}")
        return cls(trials, since_rest, gain, lag)

    def as_dict(self) -> dict[str, float | int]:
        return dataclasses.asdict(self)

    def traits(self, initial: Persona, learning: Learning) -> Persona:
        """The persona the person plays as now: ``initial`` moved by practice and fatigue."""
        traits = {key: getattr(initial, key) for key in LEARNED}
        if learning.practice is not None:
            traits = learning.practice.at(initial, self.trials)
        if learning.fatigue is not None:
            tired = 1 + learning.fatigue.noise_per_trial * self.since_rest
            traits["motor_noise"] *= tired
            traits["target_noise"] *= tired
        return dataclasses.replace(initial, **traits)

    def pace(self, learning: Learning) -> float:
        """Their pace on their own axis, for the partner they believe they have (1: the strategy's own)."""
        adaptation = learning.adaptation
        if adaptation is None:
            return 1.0
        pace = (adaptation.reference_gain / self.partner_gain) ** adaptation.compensation
        return min(max(pace, PACE_LIMITS[0]), PACE_LIMITS[1])

    def after_trial(self, learning: Learning, wanted: np.ndarray, moved: np.ndarray, frame_duration: float) -> Learnt:
        """What they have learnt once a trial ends in which their strategy wanted ``wanted`` of the partner's axis
        (m/s, per frame) and they saw ``moved``: one more trial of practice, a rest at a block's end, and the
        estimate of the partner moved toward the gain and lag that explain the trial best."""
        trials, since_rest = self.trials + 1, self.since_rest + 1
        if learning.fatigue is not None and since_rest >= learning.fatigue.block:
            since_rest = 0  # the rest between blocks
        gain, lag = self.partner_gain, self.partner_lag
        adaptation = learning.adaptation
        fit = None if adaptation is None else fit_partner(wanted, moved, adaptation, frame_duration)
        if adaptation is not None and fit is not None:
            gain += adaptation.rate * (fit[0] - gain)
            lag += adaptation.rate * (fit[1] * frame_duration - lag)
        return Learnt(trials, since_rest, gain, lag)


def fit_partner(
    wanted: np.ndarray, moved: np.ndarray, adaptation: Adaptation, frame_duration: float
) -> tuple[float, int] | None:
    """The partner's gain and lag (frames) that explain a trial best: None for too short a trial, or a partner
    working against the strategy (nothing to learn of its pace)."""
    best: tuple[float, float, int] | None = None  # (explained share, gain, lag in frames)
    for lag in range(int(adaptation.max_lag / frame_duration) + 1):
        w, v = wanted[: len(wanted) - lag], moved[lag:]
        keep = np.abs(w) > MIN_WANTED
        if keep.sum() < 5:
            break
        w, v = w[keep], v[keep]
        gain = float(w @ v / (w @ w))
        explained = gain * float(w @ v) / max(float(v @ v), 1e-12)
        if best is None or explained > best[0]:
            best = (explained, gain, lag)
    if best is None or not best[1] > 0:
        return None
    return best[1], best[2]


class AdaptiveHuman(ScriptedHuman):
    """A ``ScriptedHuman`` whose traits and pace change between trials (module docstring)."""

    def __init__(
        self,
        persona: Persona,
        learning: Learning,
        *,
        seed: int | None = None,
        config: MazeConfig | None = None,
    ) -> None:
        super().__init__(persona, seed=seed, config=config)
        self.initial, self.learning = persona, learning
        self.learnt = Learnt.fresh(learning)
        self._wanted: list[float] = []  # per frame: the partner-axis velocity the person's strategy wanted ...
        self._moved: list[float] = []  # ... and the one they saw
        self._update_traits()

    # -- between trials ------------------------------------------------------------------------------------------
    def reset(self, seat: str, *, seed: int | None = None) -> None:
        if self._wanted:  # a trial played where no one called observe (a loop of its own): learn from it now
            self._end_trial()
        super().reset(seat, seed=seed)

    def observe(self, transition: Transition) -> None:
        """At a trial's last frame, learn from it: so a checkpoint written when a trial ends holds what it taught."""
        if transition["terminated"] or transition["truncated"]:
            self._end_trial()

    def _end_trial(self) -> None:
        wanted, moved = np.asarray(self._wanted), np.asarray(self._moved)
        self.learnt = self.learnt.after_trial(self.learning, wanted, moved, self.config.frame_duration)
        self._wanted, self._moved = [], []
        self._update_traits()

    def _update_traits(self) -> None:
        self._take(self.learnt.traits(self.initial, self.learning))
        self.pace = self.learnt.pace(self.learning)

    # -- within a trial ------------------------------------------------------------------------------------------
    def _saw(self, perceived: list[float]) -> None:
        if self.learning.adaptation is not None:  # what the strategy wanted of the partner's axis, and what was seen
            partner = AXIS["tilt_y" if self.seat == "tilt_x" else "tilt_x"].coord
            self._wanted.append(wanted_velocity(perceived, self.config, self.gains, self._aim)[partner])
            self._moved.append(perceived[2 + partner])
        else:
            self._wanted.append(0.0)  # only counts the trial

    # -- what was learnt -----------------------------------------------------------------------------------------
    def learnt_state(self) -> dict[str, float | int]:
        """What the person has learnt: their practice, fatigue and estimate of the partner."""
        return self.learnt.as_dict()

    def load_learnt_state(self, state: dict[str, Any]) -> None:
        """Take up where ``learnt_state()`` left off (a resumed run)."""
        self.learnt = Learnt.parse(state, self.name)
        self._wanted, self._moved = [], []
        self._update_traits()

    def describe(self) -> PartnerDescription:
        described = super().describe()
        return {**described, "kind": "adaptive",
                "params": {**described.get("params", {}), "learnt": self.learnt_state()}}  # fmt: skip


def load_adaptive_personas(path: str | Path | None = None) -> dict[str, tuple[Persona, Learning]]:
    """The adaptive persona table: the one shipped with coplay (``adaptive_personas.toml``), or a file like it."""
    table = read_persona_table(path, "adaptive_personas.toml", "adaptive persona table")
    people = {}
    for name, values in table.items():
        tables = {key: values.pop(key) for key in ("practice", "fatigue", "adaptation") if key in values}
        people[name] = (persona_from_table(name, values), Learning.from_tables(name, tables))
    return people


def make_adaptive(name: str, *, config: MazeConfig | None = None, seed: int | None = None) -> AdaptiveHuman:
    """The adaptive persona ``name`` of the shipped table, fresh (nothing learnt yet)."""
    people = load_adaptive_personas()
    if name not in people:
        raise ConfigError(f"unknown adaptive persona {name!r}; known: {', '.join(people)}")
    persona, learning = people[name]
    return AdaptiveHuman(persona, learning, config=config, seed=seed)
