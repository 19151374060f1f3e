"""The control frame's clock: frames of one period on a monotonic deadline.

A late frame does not push every later one back; the clock counts how late each frame's work ran. The lab's
real tray and ``coplay serve``'s paced tray both keep time with it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from coplay.clock.safety import log
from coplay.clock.timing import DEFAULT_TIMING
from coplay.core.config import MazeConfig


@dataclass
class FrameClock:
    """Control frames of ``period`` seconds (the maze's ``frame_duration``) on a monotonic deadline clock.

    ``begin()`` starts a frame; ``wait(poll)`` returns at its deadline, calling
    ``poll()`` every ``poll_interval`` (``LabTiming.frame_poll``) while it waits (the tray watches tracking
    and feeds the robot's watchdog there); ``poll`` returning True ends the
    wait early. A frame whose work ran past its deadline is an overrun: it is
    counted, warned about, and the next deadline restarts from now.
    """

    period: float = MazeConfig().frame_duration
    poll_interval: float = DEFAULT_TIMING.frame_poll
    clock: Callable[[], float] = time.monotonic
    sleep: Callable[[float], None] = time.sleep
    frames: int = 0
    overruns: int = 0
    jitter: list[float] = field(default_factory=list)  # how late each wait woke, s
    _deadline: float | None = None

    def begin(self) -> float:
        """Start a frame; its start time."""
        now = self.clock()
        if self._deadline is None or now >= self._deadline + self.period or now < self._deadline:
            # The first frame, after a pause (a rest between trials), or after a frame that ended early (a fault):
            # from the old deadline the frame would last up to two periods, longer than the governor assumes.
            self._deadline = now
        start = self._deadline
        self._deadline = start + self.period
        self.frames += 1
        return start

    @property
    def deadline(self) -> float | None:
        """The current frame's deadline (None before the first frame)."""
        return self._deadline

    def wait(self, poll: Callable[[], bool] | None = None) -> bool:
        """Wait for the frame's deadline; True if ``poll`` ended it early."""
        if self._deadline is None:
            raise RuntimeError("FrameClock.wait() before begin()")
        now = self.clock()
        if now > self._deadline:
            self.overruns += 1
            log.warning("control frame %d overran its deadline by %.1f ms", self.frames, 1e3 * (now - self._deadline))
            self.jitter.append(now - self._deadline)  # this frame's lateness, recorded with it
            self._deadline = now
            return bool(poll and poll())
        while True:
            if poll is not None and poll():
                return True
            left = self._deadline - self.clock()
            if left <= 0:
                self.jitter.append(-left)
                return False
            self.sleep(min(left, self.poll_interval))

    def stats(self) -> dict[str, float]:
        """Frames, overruns, and the wake-up jitter (mean and max, ms)."""
        late = self.jitter or [0.0]
        return {
            "frames": self.frames,
            "overruns": self.overruns,
            "jitter_mean_ms": 1e3 * sum(late) / len(late),
            "jitter_max_ms": 1e3 * max(late),
        }
