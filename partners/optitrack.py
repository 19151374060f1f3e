"""``OptiTrackHuman``: a person in a seat, steering with a handheld tray that OptiTrack tracks.

As in the paper, the handheld tray's tilt about the seat's axis is the
person's intent, and the big tray follows it through the P-law
``a = clip(k_p (intent - angle), -1, 1)``, k_p by default the maze's
``MazeConfig.human_gain`` (2, the paper's; the authors' code used 5, the
``authors`` preset). The intent is recorded, so a session can be replayed closed-loop. If the
handheld tray is lost the seat holds still and says so in its step info;
the real tray ends the trial on the same loss, since it watches the
handheld bodies too.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from coplay.core.config import MazeConfig
from coplay.hardware.calibration import Calibration
from coplay.hardware.mocap import TrackingLost
from coplay.physics.tray import PHI, THETA
from coplay.play.partner import PartnerDescription, StepInfo
from partners.base import PartnerBase
from partners.waypoint import p_law

ANGLE_INDEX = {"tilt_x": THETA, "tilt_y": PHI}  # each seat's angle in the state


class OptiTrackHuman(PartnerBase):
    """The person in a seat; ``k_p`` is their P-gain, the maze's ``human_gain`` (``config``'s) unless given.

    Args:
        mocap: the motion capture (an ``OptiTrackMocap``, or anything with its ``require(body_id)``, which returns
            the body's pose or raises ``TrackingLost``).
        calibration: the lab's calibration: which rigid body is each seat's handheld tray, and its zero.
        k_p: > 0: the P-law's gain, tray rate command per rad of intent less tray angle (default: ``config``'s
            ``human_gain``).
        config: the maze, for its ``human_gain`` when ``k_p`` is not given (default ``MazeConfig()``).
        name: the partner's name, as recordings show it.

    Raises:
        ValueError: a ``k_p`` that is not > 0.
    """

    def __init__(
        self,
        mocap: Any,
        calibration: Calibration,
        *,
        k_p: float | None = None,
        config: MazeConfig | None = None,
        name: str = "optitrack-human",
    ) -> None:
        if k_p is None:
            k_p = (config or MazeConfig()).human_gain
        if not k_p > 0:
            raise ValueError(f"k_p must be > 0, got {k_p}")
        self.mocap, self.calibration, self.k_p, self.name = mocap, calibration, float(k_p), name
        self.seat: str | None = None
        self._info: StepInfo = {}

    def reset(self, seat: str, *, seed: int | None = None) -> None:
        """Take ``seat``, checking now (not mid-trial) that its handheld tray is calibrated; ``seed`` is not used.

        Raises:
            ValueError: no handheld tray calibrated for ``seat``.
            CalibrationError: no level hold (zero) calibrated for its handheld tray.
        """
        if seat not in self.calibration.handheld_bodies:
            raise ValueError(
                f"no handheld tray is calibrated for {seat} (calibrated: {sorted(self.calibration.handheld_bodies)})"
            )
        self.calibration.handheld_angle(seat, np.eye(3))  # fails now, not mid-trial, without a zero
        self.seat = seat

    def act(self, observation: np.ndarray) -> np.ndarray:
        """The P-law from the handheld tray's angle (the person's intent, rad) to the seat's rate command.

        Args:
            observation: the observation [8]; the seat's tray angle (rad) is read from it.

        Returns:
            The action [1] (float32, in [-1, 1]); 0 while the handheld tray is not tracked (``step_info()`` then
                says why, under ``tracking_lost``).

        Raises:
            RuntimeError: ``act`` before ``reset``.
        """
        if self.seat is None:
            raise RuntimeError("OptiTrackHuman.act before reset(seat)")
        try:
            pose = self.mocap.require(self.calibration.handheld_bodies[self.seat])
        except TrackingLost as lost:
            self._info = {"intent": None, "tracking_lost": lost.reason}
            return np.zeros(1, dtype=np.float32)
        intent = self.calibration.handheld_angle(self.seat, pose.rotation)
        self._info = {"intent": intent}
        return np.array([p_law(intent, float(observation[ANGLE_INDEX[self.seat]]), self.k_p)], dtype=np.float32)

    def step_info(self) -> StepInfo:
        return self._info.copy()

    def describe(self) -> PartnerDescription:
        body = None if self.seat is None else self.calibration.handheld_bodies.get(self.seat)
        return {"kind": "optitrack-human", "name": self.name, "k_p": self.k_p, "rigid_body": body}
