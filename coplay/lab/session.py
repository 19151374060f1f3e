"""``coplay lab run``: a live session, a person in one seat through OptiTrack and a SAC agent in the other.

A session config (TOML) names the participant, the seats, the protocol (from
``trainers/protocols``, such as ``co-learning``), the agent to start from,
the calibration file and the hardware's addresses::

    participant = "P3"
    human_seat = "tilt_y"              # the agent takes the other seat
    protocol = "co-learning"
    agent = "runs/pretrain/agent-tilt_x.pt"
    calibration = "lab-calibration.json"
    [robot]
    host = "192.168.1.10"
    [mocap]
    server = "192.168.1.20"
    local = "192.168.1.30"

Optional: ``seed``, ``notes``, ``compile``, ``[robot] watchdog_hz, acceleration,
frequency, connect_timeout``, ``[mocap] multicast, command_port, data_port, max_age,
clock_frequency, assumed_latency``,
``[human] k_p`` (the person's P-gain; the maze's ``human_gain`` by default), ``[cue] kind``
(bell, wav, none) and ``[maze]`` (MazeConfig fields to change, such as ``max_frames``).
``watchdog_hz``, ``connect_timeout``, ``max_age`` and ``assumed_latency`` are ``LabTiming``
fields (``coplay.clock.timing``); the rest of the lab's timing keeps its defaults.
Paths are relative to the config. The session plays the protocol's blocks
with rests between them (the operator presses Enter to go on), three beeps
before each trial and one at its end, a status line after each trial, every
frame recorded (``DIR/recording``), and the agent and its buffer checkpointed
after every trial, so that ``--resume`` continues a session that crashed at
the next trial. Whatever happens, the robot is stopped (``speedStop``,
``stopScript``) before the process exits.

The robot, the mocap and the frame clock run in a process of their own
(``coplay.hardware.realtime``): learning, compiling and recording here cannot
starve the watchdog or delay a frame's commands.
"""

from __future__ import annotations

import gc
import logging
import sys
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from coplay.clock.timing import LabTiming
from coplay.core.errors import ConfigError
from coplay.core.files import read_text
from coplay.env import SEATS, other_seat
from coplay.live.summary import TrialSummary
from coplay.live.warm_up import warm_up

TOP_KEYS = {"participant", "human_seat", "protocol", "agent", "calibration", "seed", "notes", "compile", "robot",
            "mocap", "human", "cue", "maze"}  # fmt: skip
SECTION_KEYS = {
    "robot": {"host", "watchdog_hz", "acceleration", "frequency", "connect_timeout"},
    "mocap": {
        "server",
        "local",
        "multicast",
        "multicast_address",
        "command_port",
        "data_port",
        "max_age",
        "clock_frequency",
        "assumed_latency",
    },  # fmt: skip
    "human": {"k_p"},
    "cue": {"kind"},
}
# The keys of [robot] and [mocap] that are LabTiming fields: they go to every part of the lab, not one constructor.
TIMING_KEYS = {"robot": ("watchdog_hz", "connect_timeout"), "mocap": ("max_age", "assumed_latency")}


class SessionConfigError(ConfigError):
    """A session config that is missing, not TOML, or not a valid session."""


@dataclass(frozen=True)
class SessionConfig:
    participant: str
    human_seat: str
    protocol: str
    calibration: Path
    agent: Path | None = None
    seed: int = 0
    notes: str = ""
    compile: bool = False  # a compiled update's warm-up would stall the first rest by 15-45 s
    robot: dict[str, Any] = field(default_factory=dict)
    mocap: dict[str, Any] = field(default_factory=dict)
    human: dict[str, Any] = field(default_factory=dict)
    cue: str = "bell"
    maze: dict[str, Any] = field(default_factory=dict)  # MazeConfig fields to change (a shorter trial, ...)
    source: str = ""

    @property
    def agent_seat(self) -> str:
        return other_seat(self.human_seat)

    @classmethod
    def load(cls, path: str | Path) -> SessionConfig:
        path = Path(path)
        data = read_text(path, "session config", tomllib.loads, corrupt=(tomllib.TOMLDecodeError,),
                         problem="not valid TOML", error=SessionConfigError)  # fmt: skip
        return cls.parse(data, str(path), base=path.parent)

    @classmethod
    def parse(cls, data: dict[str, Any], source: str = "<session>", *, base: Path | None = None) -> SessionConfig:
        base = base or Path.cwd()
        unknown = sorted(set(data) - TOP_KEYS)
        if unknown:
            raise SessionConfigError(f"{source}: unknown key(s) {unknown}; a session has {sorted(TOP_KEYS)}")
        for key in ("participant", "human_seat", "protocol", "calibration"):
            if not isinstance(data.get(key), str) or not data[key]:
                raise SessionConfigError(f"{source}: {key} is required (a string)")
        if data["human_seat"] not in SEATS:
            raise SessionConfigError(f"{source}: human_seat must be one of {SEATS}, got {data['human_seat']!r}")
        for section, keys in SECTION_KEYS.items():
            extra = sorted(set(data.get(section, {})) - keys)
            if extra:
                raise SessionConfigError(f"{source} [{section}]: unknown key(s) {extra}; it takes {sorted(keys)}")
        if "host" not in data.get("robot", {}) or "server" not in data.get("mocap", {}):
            raise SessionConfigError(f"{source}: give [robot] host and [mocap] server (the hardware's addresses)")
        return cls(
            participant=data["participant"], human_seat=data["human_seat"], protocol=data["protocol"],
            calibration=base / data["calibration"], agent=base / data["agent"] if data.get("agent") else None,
            seed=int(data.get("seed", 0)), notes=str(data.get("notes", "")), compile=bool(data.get("compile", False)),
            robot=dict(data["robot"]), mocap=dict(data["mocap"]), human=dict(data.get("human", {})),
            cue=str(data.get("cue", {}).get("kind", "bell")), maze=dict(data.get("maze", {})), source=source,
        )  # fmt: skip


def _wait_for_enter(step: int) -> None:
    input(f"\nrest after step {step + 1}: press Enter to go on ")


class LabSession:
    """One session of ``config`` in the folder ``out``. ``run()`` plays it; ``resume=True`` continues it."""

    def __init__(
        self,
        config: SessionConfig,
        out: str | Path,
        *,
        cue: Any = None,
        on_rest: Callable[[int], None] = _wait_for_enter,
        progress: bool = True,
    ) -> None:
        from coplay.hardware.cues import make_cue

        self.config, self.out, self.on_rest, self.progress = config, Path(out), on_rest, progress
        self.cue = cue if cue is not None else make_cue(config.cue)
        self.maze = self._maze()  # the config's [maze] checked now, before any hardware is touched
        self.tray: Any = None
        self.summary: dict[str, Any] = {}

    def run(self, *, resume: bool = False) -> list[dict[str, Any]]:
        """Play the session; its trial history. The robot is stopped on the way out, whatever happened."""
        from coplay.clock.safety import lab_log
        from coplay.hardware.calibration import Calibration
        from coplay.hardware.realtime import LabSpec, RealtimeTray

        cfg = self.config
        calibration = Calibration.load(cfg.calibration)
        if not calibration.mount:
            raise SessionConfigError(f"{cfg.calibration}: no robot mount calibrated (the tray's axes in the base)")
        # speedL must ramp at the acceleration the governor bounds (TrayLimits.max_accel): neither slower nor faster.
        # The controller stops the robot if coplay is silent for 1 / watchdog_hz (one frame by default):
        # commands are cut so that the limits hold even if one is held that long past its frame. A shorter
        # watchdog tripped now and then on a loaded machine, when a stall of the interpreter held the
        # thread that feeds it past 100 ms.
        maze = self.maze
        options = {"acceleration": maze.limits.max_accel, "watchdog_hz": 1.0 / maze.frame_duration, **cfg.robot}
        if options["acceleration"] != maze.limits.max_accel:
            raise SessionConfigError(
                f"{cfg.source} [robot]: acceleration {options['acceleration']} is not the {maze.limits.max_accel} "
                "rad/s^2 the governor bounds speedL's ramp by (TrayLimits.max_accel): slower, the tray could not stop "
                "where it expects; faster, it would run further than it allows for: leave [robot] acceleration out"
            )
        if options["watchdog_hz"] < 1.0 / maze.frame_duration:
            raise SessionConfigError(
                f"{cfg.source} [robot]: watchdog_hz must be >= {1.0 / maze.frame_duration:g}: the robot must stop "
                "within one control frame if coplay falls silent"
            )
        mocap_options = dict(cfg.mocap)
        self.timing = self._timing(options, mocap_options)  # takes its keys out of both
        warm_up(self.maze, agent_seat=cfg.agent_seat, compile=cfg.compile)  # before the watchdog is armed
        # A full garbage collection over torch's half a million objects holds the interpreter for 0.3 to 0.7 s: in
        # a trial that is a late command, and the tray stopped. Frozen objects are not collected again.
        gc.collect()
        gc.freeze()
        self.out.mkdir(parents=True, exist_ok=True)
        handler = lab_log(self.out / "lab.log")  # every safety event and overrun, with its time
        spec = LabSpec(calibration, maze, options.pop("host"), robot_options=options, mocap_options=mocap_options,
                       tray_options={"human_seats": [cfg.human_seat]}, log_file=str(self.out / "lab.log"),
                       timing=self.timing)  # fmt: skip
        try:
            with RealtimeTray(spec) as tray:  # the robot is stopped on any way out, Ctrl-C included
                self.tray = tray
                return self._play(tray, calibration, resume)
        except Exception as error:
            logging.getLogger("coplay.lab").error("session ended: %s: %s", type(error).__name__, error)
            raise
        finally:
            gc.unfreeze()
            logging.getLogger("coplay.lab").removeHandler(handler)
            handler.close()

    def _timing(self, robot: dict[str, Any], mocap: dict[str, Any]) -> LabTiming:
        """The lab's timing: the config's [robot] and [mocap] timing keys (taken out of ``robot`` and ``mocap``),
        and a command's hold (``command_gap``) of one watchdog period; every other field its default."""
        fields: dict[str, float] = {}
        for name, section in (("robot", robot), ("mocap", mocap)):
            for key in TIMING_KEYS[name]:
                if key in section:
                    fields[key] = section.pop(key)
        try:
            return LabTiming(**fields, command_gap=1.0 / fields["watchdog_hz"])
        except ValueError as error:
            raise SessionConfigError(f"{self.config.source}: {error}") from None

    def _play(self, tray: Any, calibration: Any, resume: bool) -> list[dict[str, Any]]:
        from coplay.env import MazeEnv
        from coplay.live import LivePlan, LiveSession
        from partners.optitrack import OptiTrackHuman

        cfg = self.config
        env = MazeEnv(backend=tray)
        # The person's P-gain: the session's [human] k_p if it sets one, else the maze's (MazeConfig.human_gain).
        k_p = None if "k_p" not in cfg.human else float(cfg.human["k_p"])
        human = OptiTrackHuman(tray.mocap, calibration, k_p=k_p, config=env.config, name=cfg.participant)
        plan = LivePlan(participant=cfg.participant, humans={cfg.human_seat: f"optitrack-human:{cfg.participant}"},
                        protocol=cfg.protocol, agent=None if cfg.agent is None else str(cfg.agent), seed=cfg.seed,
                        compile=cfg.compile, notes=cfg.notes)  # fmt: skip
        session = LiveSession(
            plan,
            env,
            {cfg.human_seat: human},
            self.out,
            progress=self.progress,
            on_rest=self.on_rest,
            on_trial_start=self._trial_start,
            on_trial_end=self._trial_end,
        )
        self._session = session
        return session.run(resume=resume)

    def _maze(self) -> Any:
        from coplay.core.config import config_from_dict

        try:
            return config_from_dict(self.config.maze, f"{self.config.source} [maze]")
        except ConfigError as error:
            raise SessionConfigError(str(error)) from None

    # -- hooks ----------------------------------------------------------------------------------
    def _trial_start(self, trial: int) -> None:
        self.cue.countdown()

    def _trial_end(self, row: dict[str, Any]) -> None:
        self.cue.end()
        clock = self.tray.stats()
        latencies = clock.pop("latencies")
        clock["realtime_nice"] = self.tray.niceness
        summary = TrialSummary.after(row, self._session.history, latencies_ms=[1e3 * s for s in latencies],
                                     late_frames=clock["overruns"], tray=clock)  # fmt: skip
        summary.write(self.out)
        self.summary = summary.to_dict()
        print(summary.line("latency"), file=sys.stderr, flush=True)
