"""``LabTiming``: every timing number of the lab (deadlines, timeouts, waits, watchdog periods) in one place.

The robot (``URRobot``), the mocap (``OptiTrackMocap``), the tray (``RealTray``), the real-time process
(``RealtimeTray``) and the cues each take a ``LabTiming`` (``LabTiming()`` by default) and read their numbers
from it. A session sets the fields its config names (``[robot] watchdog_hz, connect_timeout``,
``[mocap] max_age, assumed_latency``; ``command_gap`` follows the watchdog); the rest are these defaults.

Seconds unless a name says otherwise. The control frame itself (0.2 s) is the maze's (``MazeConfig.frame_duration``),
and the physical limits (``MAX_BALL_SPEED``, ``MAX_TILT_RATE``, ``MAX_DISTANCE``, ``ANGLE_SLACK``) stay with the
checks that use them: they are not timing.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

__all__ = ["DEFAULT_TIMING", "LabTiming"]

RATES = ("watchdog_hz",)  # Hz, > 0; every other field is a duration in seconds, >= 0


@dataclass(frozen=True)
class LabTiming:
    """The lab's timing. Each field is finite; durations are >= 0 s, rates > 0 Hz (checked on construction)."""

    # -- the robot (URRobot) ------------------------------------------------------------------------------------
    # Hz: the controller stops the robot when coplay is silent for 1 / watchdog_hz. A session sets it to one control
    # frame (5 Hz) unless its [robot] watchdog_hz says otherwise; 10 Hz is for a URRobot used on its own.
    watchdog_hz: float = 10.0
    # s: how long each of the controller's three ports may take to answer before connect() gives up (so connect()
    # fails within 6 x this: a connect and up to two reads a port). A controller on the lab's switch answers in ms.
    connect_timeout: float = 2.0
    # s: how long the controller's state clock may stand still before the link counts as lost. It streams every 8 ms
    # (CB3, 125 Hz) or 2 ms (e-Series): 0.25 s is some 30 missed states, never a slow network, and still well
    # inside the one-frame watchdog.
    max_silence: float = 0.25
    # s: speedL's ``t``, how long the controller blocks on each command; 0 returns at once (ur_rtde's default), so
    # the frame clock, not the controller, paces the commands.
    command_time: float = 0.0

    # -- the mocap (OptiTrackMocap) -----------------------------------------------------------------------------
    # s: a frame older than this (since it arrived) is stale, and ``require`` refuses its bodies: half a control
    # frame, so a stream that stopped ends the frame it stopped in; at Motive's usual 120 Hz, a dozen frames lost.
    max_age: float = 0.1
    # s: the cameras' exposure to the frame's arrival here, assumed when Motive's clock rate is not known (natnet
    # does not read it). Motive's own exposure-to-transmit is a few ms (5.5 ms in the recorded frames); this is a
    # pessimistic bound that also covers the network and a busy Motive host, so a measurement's age errs old.
    assumed_latency: float = 0.15
    # s: how long ``OptiTrackMocap.start`` waits for Motive's SERVERINFO: an answer on a LAN takes ms, so this only
    # bounds the wait for a Motive that is not there.
    mocap_connect_timeout: float = 5.0
    # s: how long ``wait_for_frame`` (and each frame ``coplay lab calibrate`` averages) waits for the next frame:
    # over a hundred of Motive's frame periods.
    frame_wait: float = 1.0

    # -- the control frame and the tray (FrameClock, RealTray) --------------------------------------------------
    # s: while a frame waits for its deadline, the tray polls tracking and kicks the watchdog this often ("at mocap
    # rate", docs/lab.md): a tracking loss is acted on within about one mocap frame.
    frame_poll: float = 0.01
    # s: from sending a command to the drive acting on it (the governor allows for it); an estimate: ur_rtde's
    # send plus about one controller cycle (8 ms on a CB3).
    command_delay: float = 0.01
    # s: the most a command may outlast its frame, the watchdog's period: the governor cuts each command so that the
    # limits hold even if it is carried out this much longer. A session sets it to 1 / watchdog_hz.
    command_gap: float = 0.1
    # s: time constant of the low-pass filter on the finite-difference velocities (ball and tray): a few mocap
    # frames, enough to smooth the differences' noise, a quarter of a control frame of lag.
    filter_time: float = 0.05
    # s: how far back the tray keeps the commands it sent, for the governor's model of the drive; far older than any
    # measurement that passes the mocap's staleness check (max_age + assumed_latency).
    history_horizon: float = 2.0
    # s: while the tray waits stopped (a pause between jogs, tracking coming back), it kicks the watchdog this often:
    # half the shortest watchdog period here (10 Hz), a quarter of a session's (one frame).
    pause_kick: float = 0.05
    # s: the reset's (and the pre-flight's) control period: a quarter of a control frame, to steer a rolling ball.
    reset_period: float = 0.05
    # s: the longest a reset (rolling the ball to the start, or waiting for tracking to come back) may take before it
    # fails with TrayFault; the authors' resets took a few seconds.
    reset_timeout: float = 30.0
    # s: the ball must be at the start and still this long before a reset counts as settled, so that a ball that
    # only stops for a moment (rebounding off a wall) does not count.
    settle_time: float = 1.0
    # s: each of the pre-flight's open-loop jogs (at 0.05 rad/s: 0.02 rad, plainly visible to mocap, a fifth of the
    # angle limit).
    jog_time: float = 0.4
    # s: after a jog, the tray waits stopped this long for the drive to come to rest (two response times).
    jog_rest: float = 0.1
    # s: after the jogs, the pre-flight levels the tray for this long before it says the lab is ready.
    preflight_level_time: float = 1.0

    # -- the real-time process (RealtimeTray) -------------------------------------------------------------------
    # s: between requests the child kicks the watchdog and watches a moving tray this often: a tenth of a session's
    # watchdog period, so a stall of several kicks still does not trip it.
    idle_interval: float = 0.02
    # s: how long the child may take to say it is ready: the mocap and robot connected and the pre-flight run.
    start_timeout: float = 60.0
    # s: how long the session waits for an answer beyond what the request itself takes: past it, the child is taken to
    # have hung, it is killed, and the controller's watchdog stops the robot.
    answer_margin: float = 5.0
    # s: what the session's OptiTrackHuman allows the child's mocap to answer ``require`` in (plus answer_margin).
    remote_require_timeout: float = 1.0
    # s: how long ``close()`` waits for the child to end after asking it to: its own orderly shutdown, URRobot.close
    # (about 1.5 s: ur_rtde's disconnects and destructors sleep 0.5 s each) and the mocap's, with room to spare.
    close_wait: float = 5.0
    # s: how long ``close()`` waits after SIGTERM for a child busy with a request: URRobot.close takes about 2 s.
    terminate_wait: float = 10.0
    # s: how long ``close()`` waits for a child it had to kill.
    kill_wait: float = 5.0
    # s: how long a failed request waits for the child it killed (a hung child) before reporting it.
    failure_wait: float = 2.0

    # -- the cues (Bell, WavCue) --------------------------------------------------------------------------------
    # s: between the countdown's three beeps: a count a person can follow, 1.8 s in all.
    cue_gap: float = 0.6
    # s: one generated beep: short enough to sound like a beep, long enough to hear.
    beep_duration: float = 0.15
    # s: the most a WAV player may take to play one beep before it is given up on.
    player_timeout: float = 5.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            rate = f.name in RATES
            number = isinstance(value, int | float) and not isinstance(value, bool)
            if not (number and math.isfinite(value) and (value > 0 if rate else value >= 0)):
                what = "a finite number of Hz > 0" if rate else "a finite number of seconds >= 0"
                raise ValueError(f"LabTiming.{f.name}: {f.name} must be {what}, got {value!r}")
            object.__setattr__(self, f.name, float(value))

    def replace(self, **changes: float) -> LabTiming:
        """A copy with some fields changed (checked as on construction)."""
        return dataclasses.replace(self, **changes)


COUNTDOWN_BEEPS = 3  # before every trial, ``cue_gap`` apart: the lab's cue and a browser page's alike
DEFAULT_TIMING = LabTiming()  # what every part of the lab uses unless it is given another LabTiming
