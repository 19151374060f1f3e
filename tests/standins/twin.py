"""Twin mode: the UR and Motive stand-ins show one simulated lab, so the whole hardware path runs on loopback.

The UR stand-in's plant is ``TwinPlant``. It steps a MuJoCo tray (``SimLab``)
with the rates the real ``ur_rtde`` client commanded, and it plays a
scripted persona: every control frame of simulated time the persona reads
the true state and tilts its handheld tray to its intent. It publishes the
tray's angles, the ball and the handheld tilts in shared memory. The Motive
stand-in's scene is ``TwinScene``. It reads that memory and streams the
bodies in Motive's Y-up axes, so coplay sees them through the real
``natnet`` client and its ``AxisMap``.

Motive stamps each frame with the time the bodies were in their place: the plant's own time, not the
stand-in's clock. Under load the plant's thread stalls and then catches up in one step; stamped by the
clock, frames 8 ms apart would show 40 ms of motion, a jump no tray can make (``RealTray`` rightly refuses
it). While the plant stands still (stalled, or its controller killed) the world stands still with it: the
frames go on, showing the same bodies, and their stamps go on with the stand-in's clock, as a real lab's
cameras go on seeing a tray that has stopped.

The lab it shows has the calibration of ``sim_lab.identity_calibration``
(the tray body is the tray frame), Motive Y-up and an identity robot mount.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from multiprocessing import shared_memory

import numpy as np

from coplay.core.config import MazeConfig, TrayLimits
from coplay.hardware.mocap import AxisMap
from coplay.physics.tray import tray_rotation
from tests.standins.motive import Body
from tests.standins.sim_lab import BALL, HANDHELD_X, HANDHELD_Y, TRAY, SimLab
from tests.standins.ur_controller import matrix_to_rotvec

# Shared memory layout (float64): theta, phi, ball x, y, z, handheld tilt_x, handheld tilt_y, sim time, and a
# sequence number (odd while the plant writes: the scene reads again, so it never sees half of two states).
FIELDS = 9
SIM_TIME, SEQUENCE = 7, 8
Y_UP = AxisMap.y_up().matrix  # coplay = Y_UP @ motive


def matrix_quaternion(m: np.ndarray) -> tuple[float, float, float, float]:
    """(qx, qy, qz, qw) of a rotation matrix (Shepperd's method, the branch with the largest pivot)."""
    trace = float(np.trace(m))
    if trace > 0:
        s = 2 * math.sqrt(trace + 1)
        return ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4)
    i = int(np.argmax(np.diag(m)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2 * math.sqrt(1 + m[i, i] - m[j, j] - m[k, k])
    q = [0.0, 0.0, 0.0, (m[k, j] - m[j, k]) / s]
    q[i], q[j], q[k] = s / 4, (m[j, i] + m[i, j]) / s, (m[k, i] + m[i, k]) / s
    return tuple(q)


def _attach(name: str) -> tuple[shared_memory.SharedMemory, np.ndarray]:
    memory = shared_memory.SharedMemory(name=name)
    return memory, np.ndarray((FIELDS,), dtype=np.float64, buffer=memory.buf)


def publish(shared: np.ndarray, state: list[float]) -> None:
    """Write the plant's state (all fields but the sequence number) as a seqlock's writer: the count goes odd,
    the state is written, the count goes even."""
    shared[SEQUENCE] += 1
    shared[:SEQUENCE] = state
    shared[SEQUENCE] += 1


@dataclass
class TwinPlant:
    """The UR stand-in's ``plant_factory``: builds the simulated lab in the server process."""

    memory: str
    persona: str = "expert"
    human_seat: str = "tilt_y"
    start: tuple[float, float] = (-0.2195, 0.2195)

    def __call__(self):
        from partners import make_partner

        # The tray is rigid on the tool flange: the hinges follow the TCP at once (the UR's ramp is the only lag).
        rigid = MazeConfig(limits=TrayLimits(max_accel=400.0, response_time=0.0025))
        lab = SimLab(rigid, start=self.start)
        human = make_partner(f"scripted:{self.persona}", lab.tray.config, seat=self.human_seat)
        human.reset(self.human_seat, seed=0)
        memory, shared = _attach(self.memory)
        clock = {"t": 0.0, "pending": 0.0, "next_frame": 0.0, "keep": memory}
        frame, step = lab.tray.config.frame_duration, lab.tray.config.timestep

        def plant(dt: float, tcp_speed: np.ndarray) -> np.ndarray:
            # Identity mount: omega = [theta_dot, phi_dot cos(theta), phi_dot sin(theta)] (TrayMount.tcp_speed).
            theta = float(lab.tray.data.qpos[0])
            phi_rate = float(tcp_speed[4]) * math.cos(theta) + float(tcp_speed[5]) * math.sin(theta)
            lab.command(float(tcp_speed[3]), phi_rate)
            clock["pending"] += dt
            steps = int(clock["pending"] / step)
            if steps:
                lab.advance(steps * step)
                clock["pending"] -= steps * step
                clock["t"] += steps * step
            truth = lab.truth()
            if clock["t"] >= clock["next_frame"]:  # the person looks and moves the handheld tray once a frame
                clock["next_frame"] += frame
                human.act(truth.astype(np.float32))
                intent = human.step_info().get("intent")
                lab.handheld[self.human_seat] = 0.0 if intent is None else float(intent)
            theta, phi = lab.tray.data.qpos[:2]
            publish(shared, [theta, phi, *lab.tray.data.qpos[2:5], lab.handheld["tilt_x"], lab.handheld["tilt_y"],
                             clock["t"]])  # fmt: skip
            return np.concatenate([np.zeros(3), matrix_to_rotvec(tray_rotation(theta, phi))])

        return plant


@dataclass
class TwinScene:
    """The Motive stand-in's scene: the twin's bodies, in Motive's Y-up axes, and their time (``frame_time``)."""

    memory: str
    _plant_time: float = field(default=0.0, init=False, repr=False)  # the plant's time of the last call's bodies
    _stamp: tuple[float, float, float] | None = field(default=None, init=False, repr=False)  # plant, now, frame

    def _read(self) -> list[float]:
        """One whole state of the plant's: a seqlock's read (x86 keeps the plant's stores in order). A plant that
        died between its two counts (its controller killed) leaves the count odd: after 0.1 s its last state is
        taken as it stands, or the stand-in would stop streaming."""
        if not hasattr(self, "_shared"):
            self._memory, self._shared = _attach(self.memory)
        give_up = time.monotonic() + 0.1
        while True:
            before = self._shared[SEQUENCE]
            values = self._shared.tolist()
            whole = before % 2 == 0 and values[SEQUENCE] == before == self._shared[SEQUENCE]
            if whole or time.monotonic() > give_up:
                return values

    def __call__(self, now: float) -> list[Body]:
        theta, phi, bx, by, bz, hx, hy, self._plant_time, _ = self._read()

        def body(body_id: int, position, rotation: np.ndarray) -> Body:
            return Body(body_id, tuple(Y_UP.T @ np.asarray(position)), matrix_quaternion(Y_UP.T @ rotation @ Y_UP))

        return [
            body(TRAY, (0.0, 0.0, 0.0), tray_rotation(theta, phi)),
            body(BALL, (bx, by, bz), np.eye(3)),
            body(HANDHELD_X, (0.5, 0.0, 1.0), tray_rotation(hx, 0.0)),
            body(HANDHELD_Y, (0.5, 0.3, 1.0), tray_rotation(0.0, hy)),
        ]

    def frame_time(self, now: float) -> float:
        """Motive's frame time of the bodies the last call gave: it goes on by the plant's time while the plant
        moves, and by the stand-in's clock (``now``) while it stands still or starts again (a new plant)."""
        plant = self._plant_time
        if self._stamp is None:
            stamp = now
        else:
            last_plant, last_now, last_stamp = self._stamp
            stamp = last_stamp + (plant - last_plant if plant > last_plant else max(now - last_now, 1e-6))
        self._stamp = (plant, now, stamp)
        return stamp


def shared_state() -> shared_memory.SharedMemory:
    """The twin's shared memory, created by the test (it unlinks it at the end)."""
    memory = shared_memory.SharedMemory(create=True, size=FIELDS * 8)
    np.ndarray((FIELDS,), dtype=np.float64, buffer=memory.buf)[:] = 0.0
    return memory
