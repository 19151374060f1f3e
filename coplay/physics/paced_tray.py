"""``PacedTray``: the simulated tray played in real time, for a person watching in a browser.

The physics is ``MujocoTray``'s, step for step (the same governor, the same frames). What it adds is the lab's
deadline frame clock (``coplay.clock.frame_clock.FrameClock``): each ``apply`` takes one control frame of wall-clock
time, and the states inside the frame (every ``steps_per_frame / samples_per_frame`` physics steps) are handed to
``publish`` at the moments they stand for, so a page can draw the tray as it moves. A frame's physics is computed
at its start (well under a millisecond) and revealed as time passes: what the page shows is never ahead of the
clock, and the partners' next actions are taken at the frame's deadline, as in the lab.

A link that is down (``fault()`` names it, such as ``"disconnected"``) ends the trial at the next frame, with that
reason, and the tray does not move in that frame. ``stop`` set (the server is stopping) raises ``Stopped`` out of
the frame, so the trial in progress is recorded as cut short and played again when the session resumes.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

from coplay.clock.frame_clock import FrameClock
from coplay.clock.safety import safety_event
from coplay.clock.timing import DEFAULT_TIMING
from coplay.core.config import MazeConfig
from coplay.core.errors import CoplayError
from coplay.physics.mujoco_tray import MujocoTray
from coplay.physics.tray import FrameResult

# publish(wall time (s since the epoch), state, frame within the trial)
Publisher = Callable[[float, list[float], int], None]
SAMPLES_PER_FRAME = 10  # 50 states a second at 200 ms frames


class Stopped(CoplayError, RuntimeError):
    """The session is stopping (the server is shutting down): the frame in progress is abandoned."""


class PacedTray:
    """A ``Tray``: ``MujocoTray``'s physics, one frame per ``config.frame_duration`` of wall-clock time."""

    def __init__(
        self,
        config: MazeConfig | None = None,
        *,
        publish: Publisher | None = None,
        fault: Callable[[], str | None] | None = None,
        stop: threading.Event | None = None,
        samples_per_frame: int = SAMPLES_PER_FRAME,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        self.sim = MujocoTray(config)
        self.config = self.sim.config
        if not 1 <= samples_per_frame <= self.config.steps_per_frame:
            top = self.config.steps_per_frame
            raise ValueError(f"samples_per_frame must be in [1, {top}], got {samples_per_frame}")
        self.sim.trace_every = self.config.steps_per_frame // samples_per_frame
        self.publish, self.fault, self.stop = publish, fault, stop or threading.Event()
        self.wall_clock = wall_clock
        self.clock = FrameClock(period=self.config.frame_duration, poll_interval=DEFAULT_TIMING.frame_poll)
        self._frame = 0
        self.trial_lateness: list[float] = []  # ms: how late each frame of the trial in progress ended

    # -- Tray protocol ----------------------------------------------------------------------------------------------
    def check_state(self, state: np.ndarray) -> None:
        self.sim.check_state(state)

    def reset(self, state: np.ndarray) -> np.ndarray:
        s = self.sim.reset(state)
        self._frame = 0
        self.trial_lateness = []
        self._publish(self.wall_clock(), s.tolist())
        return s

    def state(self) -> np.ndarray:
        return self.sim.state()

    def apply(self, theta_rate: float, phi_rate: float) -> FrameResult:
        if self.stop.is_set():
            raise Stopped("the server is stopping")
        clock = self.clock
        begun = clock.clock()
        start = clock.begin()  # the frame's nominal start: the last frame's deadline, or now after a pause
        latency = max(0.0, begun - start)  # how long after the state it acts on the commands reach the tray
        wall_start = self.wall_clock() - (clock.clock() - start)
        self._frame += 1
        reason = self.fault() if self.fault is not None else None
        if reason is not None:
            event = safety_event(reason, f"the page's link is down in frame {self._frame}: the trial ends")
            return FrameResult(self.sim.state(), False, (0.0, 0.0), (False, False), reason, (event,), (latency, 0.0))
        result = self.sim.apply(theta_rate, phi_rate)
        trace = self.sim.trace
        period = self.config.frame_duration
        for offset, s in trace:
            if offset >= period - 1e-9:
                break  # the frame's last state goes out at the deadline, after the clock's wait
            left = start + offset - clock.clock()
            if left > 0:
                time.sleep(left)
            self._publish(wall_start + offset, s)
        clock.wait()
        self._publish(wall_start + period, list(result.state))
        if self.stop.is_set():
            raise Stopped("the server is stopping")
        late = clock.jitter[-1] if clock.jitter else 0.0
        self.trial_lateness.append(1e3 * late)
        reason = self.fault() if self.fault is not None else None
        if reason is not None:  # the page went away during the frame: this frame stands, the trial ends with it
            event = safety_event(reason, f"the page's link went down during frame {self._frame}: the trial ends")
            return result._replace(fault=reason, events=(event,), timing=(latency, late))
        return result._replace(timing=(latency, late))

    def end_trial(self) -> None:
        """Nothing to stop: the next frame starts the clock afresh (``FrameClock.begin`` after a pause)."""

    def scene(self) -> tuple:
        return self.sim.scene()

    def close(self) -> None:
        self.sim.close()

    def stats(self) -> dict[str, float]:
        """The frame clock's frames, overruns (late frames) and wake-up jitter."""
        return self.clock.stats()

    def _publish(self, wall_time: float, state: list[float]) -> None:
        if self.publish is not None:
            self.publish(wall_time, state, self._frame)
