"""``BrowserHuman``: a person in a seat, steering from a web page (``coplay serve``).

The page sends the person's handheld angle about their axis (keys, a drag, a gamepad stick or a phone's tilt) as
their intent, as ``OptiTrackHuman`` reads a handheld tray's; the tray follows it through the paper's P-law
``a = clip(k_p (intent - angle), -1, 1)``, k_p by default the maze's ``MazeConfig.human_gain``.

At each frame the latest intent that has arrived is used: the game never waits for the page. Each frame's step
info says which intent that was, from which device, when the page took it and when it arrived (s since the
epoch, in this machine's clock), when this frame applied it, and whether it was ``held`` (no new intent since the
last frame). Before the page's first intent the person is taken to hold their tray level.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from coplay.core.config import MazeConfig
from coplay.play.partner import InputInfo, PartnerDescription, StepInfo
from partners.base import PartnerBase
from partners.link import SeatLink
from partners.waypoint import AXIS, p_law


class BrowserHuman(PartnerBase):
    """The person on ``link``'s page; ``k_p`` is their P-gain, the maze's ``human_gain`` unless given.

    ``on_input(info)``, if given, hears each frame's input info as it is taken (a session's status line).
    """

    def __init__(
        self,
        link: SeatLink,
        *,
        k_p: float | None = None,
        config: MazeConfig | None = None,
        name: str = "browser-human",
        clock: Callable[[], float] = time.time,
        on_input: Callable[[InputInfo], None] | None = None,
    ) -> None:
        if k_p is None:
            k_p = (config or MazeConfig()).human_gain
        if not k_p > 0:
            raise ValueError(f"k_p must be > 0, got {k_p}")
        self.link, self.k_p, self.name, self.clock, self.on_input = link, float(k_p), name, clock, on_input
        self.seat: str | None = None
        self._info: StepInfo = {}

    def reset(self, seat: str, *, seed: int | None = None) -> None:
        if seat != self.link.seat:
            raise ValueError(f"this person's page is linked to {self.link.seat}, not {seat}")
        self.seat = seat

    def act(self, observation: np.ndarray) -> np.ndarray:
        if self.seat is None:
            raise RuntimeError("BrowserHuman.act before reset(seat)")
        intent, fresh = self.link.take()
        applied = self.clock()
        angle = 0.0 if intent is None else intent.angle
        info: InputInfo = {"applied": applied, "held": not fresh}
        if intent is not None:
            info = {"device": intent.device, "event_time": intent.event_time, "arrival": intent.arrival,
                    "seq": intent.seq, "clock_offset": intent.offset, **info}  # fmt: skip
        self._info = {"intent": None if intent is None else angle, "input": info}
        if self.on_input is not None:
            self.on_input(info)
        return np.array([p_law(angle, float(observation[AXIS[self.seat].angle]), self.k_p)], dtype=np.float32)

    def step_info(self) -> StepInfo:
        return self._info.copy()

    def describe(self) -> PartnerDescription:
        return {"kind": "browser-human", "name": self.name, "k_p": self.k_p}
