"""A simulated lab for tests: a MuJoCo tray moved by commanded rates, seen as a mocap would see it.

``SimLab`` advances a ``MujocoTray`` by any time step with the rates last
commanded (the watchdog's and the stops' semantics are the robot's, not its
own). It gives the tray's and the ball's world poses, as Motive mapped to z
up would report them for a calibration whose tray body is the tray frame
itself. ``FakeRobot``, ``FakeMocap`` and ``VirtualTime`` put it behind
``RealTray`` in one process, with simulated time, for behaviour tests of the
tray's logic; the loopback tests put the same plant behind the real
protocol servers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from coplay.core.config import MazeConfig
from coplay.hardware.calibration import Calibration
from coplay.hardware.mocap import TrackingLost
from coplay.physics.mujoco_tray import MujocoTray
from coplay.physics.tray import tray_rotation

TRAY, BALL, HANDHELD_X, HANDHELD_Y = 1, 2, 3, 4


def identity_calibration(**changes) -> Calibration:
    """The calibration of a lab whose tray body is the tray frame itself (what SimLab reports)."""
    facts = dict(
        tray_body=TRAY, ball_body=BALL, handheld_bodies={"tilt_x": HANDHELD_X, "tilt_y": HANDHELD_Y},
        body_to_tray=np.eye(3), centre_in_body=np.zeros(3), handheld_zero={"tilt_x": np.eye(3), "tilt_y": np.eye(3)},
    )  # fmt: skip
    return Calibration(**{**facts, **changes})


class SimLab:
    """``clamped=False`` takes away the model's own hard stops (the hinges' range, the servos' control range), as
    a robot would have none at the tray's limits: then only coplay's code keeps the tray inside them."""

    def __init__(self, config: MazeConfig | None = None, start=(-0.15, 0.15), *, clamped: bool = True) -> None:
        self.tray = MujocoTray(config or MazeConfig())
        if not clamped:
            self.tray.model.jnt_limited[:2] = 0
            self.tray.model.actuator_ctrllimited[:] = 0
        self.tray.reset(np.array([*start, 0, 0, 0, 0, 0, 0], dtype=float))
        self.rates = (0.0, 0.0)
        self.handheld = {"tilt_x": 0.0, "tilt_y": 0.0}  # the handheld trays' tilts, set by a test or a persona

    def command(self, theta_rate: float, phi_rate: float) -> None:
        self.rates = (float(theta_rate), float(phi_rate))

    def advance(self, dt: float) -> None:
        """Hold the commanded rates for ``dt`` s of simulated time."""
        steps = max(0, round(dt / self.tray.config.timestep))
        if steps:
            self.tray.data.ctrl[:] = self.rates
            mujoco.mj_step(self.tray.model, self.tray.data, nstep=steps)
            self.tray._state = self.tray._read()

    def truth(self) -> np.ndarray:
        return self.tray.state()

    def poses(self) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Rigid bodies as mocap sees them: id -> (position, rotation) in the world, z up."""
        theta, phi = self.tray.data.qpos[:2]
        ball = np.array(self.tray.data.qpos[2:5])
        handheld = {
            HANDHELD_X: tray_rotation(self.handheld["tilt_x"], 0.0),
            HANDHELD_Y: tray_rotation(0.0, self.handheld["tilt_y"]),
        }
        bodies = {TRAY: (np.zeros(3), tray_rotation(theta, phi)), BALL: (ball, np.eye(3))}
        bodies.update({body: (np.array([0.5, 0.0, 1.0]), rotation) for body, rotation in handheld.items()})
        return bodies


class VirtualTime:
    """Simulated seconds: ``sleep`` advances the lab, ``now`` reads the clock; ``angles`` keeps the tray's angles
    after every step of it, so a test can check them at every instant it simulated."""

    def __init__(self, lab: SimLab) -> None:
        self.lab, self.t = lab, 0.0
        self.angles: list[tuple[float, float]] = []
        self.history: list[tuple[float, dict]] = []  # (time, poses) after every step, for a delayed mocap

    def now(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.lab.advance(dt)
        self.t += dt
        self.angles.append(tuple(float(a) for a in self.lab.tray.data.qpos[:2]))
        self.history.append((self.t, self.lab.poses()))
        del self.history[:-200]


@dataclass
class Pose:
    position: np.ndarray
    rotation: np.ndarray
    received: float
    frame_number: int
    tracking_valid: bool = True

    @property
    def exposure(self) -> float:
        return self.received  # simulated mocap: the frame is taken as it arrives

    @property
    def taken(self) -> tuple[float, float]:
        return self.received, self.received

    @property
    def mocap_timestamp(self) -> float:
        return self.received


class FakeMocap:
    """``require`` as OptiTrackMocap has it, over SimLab, at 100 Hz of simulated time; bodies can be lost."""

    def __init__(self, lab: SimLab, time: VirtualTime, rate: float = 100.0) -> None:
        self.lab, self.time, self.rate = lab, time, rate
        self.lost: set[int] = set()

    def require(self, body_id: int, now: float | None = None) -> Pose:
        if body_id in self.lost:
            raise TrackingLost(f"body {body_id} not tracked")
        frame = int(self.time.now() * self.rate)
        position, rotation = self.lab.poses()[body_id]
        return Pose(position, rotation, frame / self.rate, frame)


@dataclass
class Status:
    stop_reason: str | None = None


class FakeRobot:
    """``URRobot``'s calls over SimLab: rates go straight to the plant; stops can be requested by a test."""

    def __init__(self, lab: SimLab) -> None:
        self.lab = lab
        self.log: list[tuple] = []
        self.stopped: str | None = None
        self.pose_safe = True

    def send_tray_rates(self, theta_rate: float, phi_rate: float, *angles: float) -> bool:
        self.log.append(("speed", theta_rate, phi_rate))
        if self.stopped:
            return False
        self.lab.command(theta_rate, phi_rate)
        return True

    def kick(self) -> None:
        self.log.append(("kick",))

    def stop(self) -> bool:
        self.log.append(("stop",))
        self.lab.command(0.0, 0.0)
        return True

    def status(self) -> Status:
        return Status(self.stopped)

    def pose_within_safety_limits(self) -> bool:
        return self.pose_safe


class DelayedMocap(FakeMocap):
    """Poses that arrive ``delay(now)`` s after the cameras took them, stamped only with their arrival, as natnet
    delivers them when Motive's clock rate is not known."""

    def __init__(self, lab: SimLab, time: VirtualTime, delay, assumed_latency: float, rate: float = 100.0) -> None:
        super().__init__(lab, time, rate)
        self.delay, self.assumed_latency = delay, assumed_latency
        self.bad: set[int] = set()  # bodies whose next pose is NaN (then cleared)

    def require(self, body_id: int, now: float | None = None):
        from coplay.hardware.mocap import BodyPose

        if body_id in self.lost:
            raise TrackingLost(f"body {body_id} not tracked")
        t = self.time.now()
        taken = t - self.delay(t)
        # Before the history begins the tray was at rest as it started, and the cameras saw it so, frame by frame.
        before = (math.floor(taken * self.rate) / self.rate, self.lab.poses())
        at, poses = next(((at, p) for at, p in reversed(self.time.history) if at <= taken), before)
        position, rotation = poses[body_id]
        if body_id in self.bad:  # one NaN sample, as a mocap that does not check would pass it on
            self.bad.discard(body_id)
            position = np.full(3, np.nan)
        frame = round(at * self.rate)  # the frame the cameras took at ``at``, stamped by Motive with that time
        return BodyPose(body_id, position, rotation, True, frame, t, at,
                        assumed_latency=self.assumed_latency)  # fmt: skip
