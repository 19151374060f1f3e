"""The Partner protocol and the types that cross it: whatever fills one seat of the maze.

It lives in the play layer, below every partner, so that the play loop, the
single-seat env and the trainers know what a partner is without importing one.
"""

from __future__ import annotations

from typing import Any, NotRequired, Protocol, TypedDict, runtime_checkable

import numpy as np

from coplay.physics.tray import STATE_NAMES

OBSERVATION_SIZE = len(STATE_NAMES)


class SeatInfo(TypedDict):
    """A seat's ``info`` from ``MazeEnv.reset`` and ``MazeEnv.step`` (both seats get equal copies)."""

    frame: int  # control frames played in this trial so far
    score: int  # the paper's score: max_frames minus the frames used on success, else 0
    success: bool
    start_corner: int | None  # index into the config's starts; None for a trial started from a given state
    truncation_reason: str | None  # "time_limit", or a real tray's fault ("tracking_lost", ...); None if not truncated
    action_clipped: dict[str, bool]  # per seat: the action lay outside [-1, 1]
    rate_limited: dict[str, bool]  # per seat: the tray's limits changed the commanded rate
    applied_rate: dict[str, float]  # per seat: the rate (rad/s) the tray carried out
    timing: NotRequired[dict[str, float]]  # a real-time frame's "latency_ms" and "late_ms"
    safety_events: NotRequired[list[dict[str, Any]]]  # a real tray's safety events in the trial so far


class StepInfo(TypedDict, total=False):
    """What a partner's ``step_info()`` says about its last ``act``, for the recording."""

    intent: float  # the target angle (rad) of a human or human model
    replay_round: int  # a replay partner: how often it has run out and started over
    replay_exhausted: bool  # a replay partner: it ran out of recorded frames


class PartnerDescription(TypedDict, total=False):
    """A partner's ``describe()``: its kind and parameters, for a recording's manifest.

    ``kind`` and ``name`` are always there; the rest depends on the kind.
    """

    kind: str
    name: str
    seat: str
    path: str
    sha256: str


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

    def reset(self, seat: str, *, seed: int | None = None) -> None: ...

    def act(self, observation: np.ndarray) -> np.ndarray: ...

    def observe(self, transition: Transition) -> None:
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
