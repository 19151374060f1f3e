"""The Partner protocol and the types that cross it: whatever fills one seat of the maze.

It lives in the play layer, below every partner, so that the play loop, the
single-seat env and the trainers know what a partner is without importing one.
"""

from __future__ import annotations

from typing import Any, Protocol, Required, TypedDict, runtime_checkable

import numpy as np

from coplay.env import SeatInfo
from coplay.physics.tray import STATE_NAMES

OBSERVATION_SIZE = len(STATE_NAMES)

__all__ = [
    "OBSERVATION_SIZE",
    "Partner",
    "PartnerBase",
    "PartnerDescription",
    "SeatInfo",
    "StepInfo",
    "Transition",
    "InputInfo",
    "check_observation",
    "step_info",
]


class InputInfo(TypedDict, total=False):
    """How a live person's intent reached the frame (``BrowserHuman``). Times: this machine's clock, s since epoch."""

    device: str  # keyboard, mouse, touch, gamepad or tilt
    event_time: float  # when the page took the input (its clock, less its measured offset from ours)
    arrival: float  # when it arrived here
    applied: float  # when this frame took it
    held: bool  # no new input arrived since the last frame: the last intent stood
    seq: int  # the input's number on its link
    clock_offset: float  # s: the page's clock less this machine's, as measured by pings (event_time is corrected)


class StepInfo(TypedDict, total=False):
    """What a partner's ``step_info()`` says about its last ``act``, for the recording."""

    intent: float | None  # the target angle (rad) of a human or human model; None where it has none
    replay_trial: int  # a replay partner: the recorded trial it plays
    replay_frame: int  # a replay partner: the recorded frame it played
    replay_round: int  # a replay partner: how often it has run out and started over
    replay_exhausted: bool  # a replay partner: it ran out of recorded frames
    tracking_lost: str  # a live human: why their handheld tray was not tracked this frame
    input: InputInfo  # a person in a browser: how this frame's intent arrived


class PartnerDescription(TypedDict, total=False):
    """A partner's ``describe()``: its kind and parameters, for a recording's manifest.

    ``kind`` and ``name`` are always there; the rest depends on the kind.
    """

    kind: Required[str]
    name: Required[str]
    params: dict[str, Any]  # a scripted, waypoint, replay or proxy partner's parameters
    seat: str  # the seat a learned agent fills
    path: str  # a learned agent's file
    file: str | None  # a proxy's file
    sha256: str | None  # the file's hash, so a manifest names exactly the agent that played
    config: dict[str, Any]  # a SAC learner's hyperparameters
    updates: int  # a SAC learner's gradient updates so far
    transitions: int  # a SAC learner's stored transitions
    k_p: float  # a live human's P-gain
    rigid_body: int | None  # a live human's handheld tray: its rigid body's id in Motive


class Transition(TypedDict):
    """One seat's share of one step of the parallel env: what a partner's ``observe`` gets.

    A TypedDict, so partners written against the plain dict keep working.
    """

    seat: str
    observation: np.ndarray  # (8,) float32, see ``coplay.physics.STATE_NAMES``
    action: np.ndarray  # (1,) in [-1, 1]
    reward: float
    next_observation: np.ndarray
    terminated: bool
    truncated: bool
    info: SeatInfo
    partner_info: StepInfo  # the partner's ``step_info()`` for the action it took


@runtime_checkable
class Partner(Protocol):
    """Fills one seat: reset at a trial's start, maps an observation to an action.

    ``act`` gets the seat's observation (8 floats, SI units, see
    ``coplay.physics.STATE_NAMES``) and returns an array of shape (1,) in
    [-1, 1]. ``observe`` sees each of the seat's transitions; learning
    partners learn from it, the rest keep the no-op default.

    Two optional hooks, with defaults in ``PartnerBase`` and used where
    present: ``step_info()`` says what the last ``act`` wants recorded
    (``intent``, the target angle in rad of a human or human model, and flags
    such as a replay running out), and ``describe()`` names the partner's
    kind and parameters for a recording's manifest.
    """

    name: str

    def reset(self, seat: str, *, seed: int | None = None) -> None:
        """Start a trial in ``seat``.

        Args:
            seat: ``"tilt_x"`` or ``"tilt_y"``, the seat this partner fills for the trial.
            seed: the trial's seed for the partner's own randomness (``coplay.play.partner_seed`` derives it
                from the run's seed, the trial and the seat); None leaves it unseeded.
        """
        ...

    def act(self, observation: np.ndarray) -> np.ndarray:
        """The action for one control frame.

        Args:
            observation: the seat's observation, 8 float32 values in SI units (``coplay.physics.STATE_NAMES``).

        Returns:
            An array of shape (1,): the axis's rate command as a share of the tray's top rate
            (``TrayLimits.max_rate``); the env clips it into [-1, 1] and refuses one that is not finite.
        """
        ...

    def observe(self, transition: Transition) -> None:
        """See the seat's transition of the frame just played (a learner stores it; the default does nothing).

        Args:
            transition: the frame's observation, action, reward, next observation and end flags.
        """
        return None


class PartnerBase:
    """Defaults for the optional parts of the protocol: no learning, nothing to record."""

    name = "partner"

    def observe(self, transition: Transition) -> None:
        return None

    def step_info(self) -> StepInfo:
        return {}

    def describe(self) -> PartnerDescription:
        return {"kind": type(self).__name__.lower(), "name": self.name}


def check_acts(partner: Any, kind: str) -> Any:
    """``partner`` if it has the ``reset()`` and ``act()`` a seat calls; TypeError naming what it must be
    (``kind``: ``"Partner"``, ``"BatchedPartner"``) otherwise."""
    for needed in ("reset", "act"):
        if not callable(getattr(partner, needed, None)):
            raise TypeError(f"the partner must have {needed}() (a {kind}); got {type(partner).__name__}")
    return partner


def step_info(partner: Any) -> StepInfo:
    """The partner's ``step_info()``, or nothing for a partner without the hook."""
    hook = getattr(partner, "step_info", None)
    return hook() if callable(hook) else {}


def check_observation(observation: Any, who: str) -> np.ndarray:
    """The observation as 8 finite float32s; ValueError naming ``who`` otherwise."""
    obs = np.asarray(observation, dtype=np.float32)
    if obs.shape != (OBSERVATION_SIZE,):
        raise ValueError(f"{who}: an observation has shape ({OBSERVATION_SIZE},), got {obs.shape}")
    if not np.isfinite(obs).all():
        raise ValueError(f"{who}: the observation is not finite: {obs.tolist()}")
    return obs
