"""The game as data: geometry, ball, drive limits, timing and rules.

Every number the simulation honours lives here, in SI units (m, kg, s, rad),
so another layout or another lab is a new ``MazeConfig``, not new code.
Defaults are the paper's values (see docs/spec.md); ``PRESETS`` names variants.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from coplay.core.errors import ConfigError

Point = tuple[float, float]
Segment = tuple[float, float, float, float]  # x0, y0, x1, y1 in the tray frame (m)


@dataclass(frozen=True)
class TrayLimits:
    """Safety limits of the tray drive, enforced before any command is applied.

    ``max_rate`` is the rotational velocity an action of 1.0 commands. The
    authors clip commands to +-1 in the robot's base frame, i.e. 1 rad/s; with
    the paper's human law (k_p = 2 on a +-0.1 rad range) a human never asks for
    more than 0.4 rad/s, the range of the test-drive grid's rates.

    The drive follows a commanded rate as a first-order lag with time constant
    ``response_time`` (like a velocity-controlled robot joint). That makes the
    angle limit exactly enforceable: theta + response_time * rate is what the
    axis would reach if commanded to stop, and the governor keeps it inside
    +-max_angle. ``max_accel`` caps the initial acceleration of a command step.

    Attributes:
        max_angle: rad, > 0: each axis's tilt stays within +-max_angle.
        max_rate: rad/s, > 0: the rotational velocity an action of 1.0 commands.
        max_accel: rad/s^2, > 0: the largest initial acceleration of a command step.
        response_time: s, > 0: the time constant of the rate servo's first-order lag.

    Raises:
        ConfigError: a limit that is not > 0, or ``max_accel * response_time < max_rate`` (then the acceleration
            cap could forbid the braking the angle limit needs).
    """

    max_angle: float = 0.1
    max_rate: float = 1.0
    max_accel: float = 20.0
    response_time: float = 0.05

    def __post_init__(self) -> None:
        for name in ("max_angle", "max_rate", "max_accel", "response_time"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"TrayLimits.{name} must be positive, got {getattr(self, name)}")
        if self.max_accel * self.response_time < self.max_rate:
            # Below this the acceleration cap could forbid the braking the angle limit needs.
            raise ConfigError(
                "TrayLimits needs max_accel * response_time >= max_rate "
                f"({self.max_accel} * {self.response_time} < {self.max_rate})"
            )


def diagonal_walls(half_size: float, opening: float) -> tuple[Segment, ...]:
    """The paper's obstacle: the y = x diagonal, with ``opening`` (m) free at the centre.

    Args:
        half_size: m: half the tray's inner side; the diagonal runs corner to corner.
        opening: m: the free gap at the centre, measured along the diagonal.

    Returns:
        The two wall segments (x0, y0, x1, y1), in m.
    """
    gap = opening / 2 / math.sqrt(2)
    return ((-half_size, -half_size, -gap, -gap), (gap, gap, half_size, half_size))


def _corner_starts(half_size: float, ball_radius: float, wall_thickness: float) -> tuple[Point, ...]:
    """Ball-at-rest positions in the three corners of the start triangle (y > x).

    In the order the authors' reset rolls the ball there, tilting the tray to
    (theta, phi) = (-0.1, -0.1), (0.1, -0.1), (-0.1, 0.1) rad.
    """
    clearance = 5e-4  # start just clear of the walls, not in contact
    edge = half_size - ball_radius - clearance
    off_diagonal = math.sqrt(2) * (ball_radius + wall_thickness / 2 + clearance)
    return ((-edge, edge), (-edge, -edge + off_diagonal), (edge - off_diagonal, edge))


BALLS = ("hollow", "solid")


@dataclass(frozen=True)
class MazeConfig:
    """Everything that defines one maze. Units: m, kg, s, rad.

    Positions are in the tray frame (m, the tray's centre at the origin); the defaults are the paper's game.

    Attributes:
        tray_size: m: the inner side of the square tray; the border walls stand outside it.
        wall_height: m: the height of every wall, border and inner.
        border_thickness: m: the border walls' thickness.
        inner_wall_thickness: m: the inner walls' thickness.
        inner_opening: m: the free gap at the centre of the paper's diagonal wall (used when ``inner_walls`` is
            None).
        inner_walls: the inner walls as segments (x0, y0, x1, y1) in m; None means the paper's diagonal, the
            y = x line with ``inner_opening`` free at the centre.
        goal_position: m: the goal hole's centre (the authors' goal centre); the hole must lie on the tray.
        goal_radius: m: the hole's radius (the 5 cm hole).
        capture_radius: m, > 0: the ball counts as in the goal with its centre within this of the goal centre ...
        capture_speed: m/s, > 0: ... moving slower than this, relative to the tray.
        ball: ``"hollow"`` (the paper's ball, which holds markers) or ``"solid"``; by default either is 6 cm
            acrylic (``ball_radius``, ``ball_density``).
        ball_radius: m (3 cm: the 6 cm ball).
        ball_density: kg/m^3 (1180: acrylic).
        shell_thickness: m: the hollow ball's shell (hollow ball only).
        friction: MuJoCo friction of the ball on the tray: sliding, torsional (m), rolling (m).
        impratio: MuJoCo's friction-to-normal impedance ratio. At 1 (MuJoCo's default) the soft rolling-friction
            constraint creeps: a ball on a held 0.03 rad tilt rolls 65% too fast; from 5 on it is within 1% of the
            closed form (docs/physics.md).
        start_positions: m: ball positions used in turn on successive resets; None means the three corners of the
            start triangle.
        limits: the tray drive's limits.
        frame_duration: s: each action is held this long; a whole number of timesteps.
        timestep: s: the physics step (docs/physics.md: validated against 2 ms).
        actuation_delay: s, >= 0: from an action to the tray starting to follow it; a whole number of timesteps.
        max_frames: >= 1: control frames in a trial before it is truncated.
        goal_reward: the reward of the frame that brings the ball into the goal.
        step_reward: the reward of every other frame.
        human_gain: the gain k_p of the paper's human P-law a = clip(k_p (intent - angle), -1, 1)
            (docs/spec.md#the-game, III-A): the human models' and the live human's (``OptiTrackHuman``) default.
        sensor_position_noise: m, >= 0: the spread of white noise on the ball's observed position.
        sensor_velocity_noise: m/s, >= 0: the spread of white noise on the ball's observed velocity.
        sensor_dropout: in [0, 1): the chance that a frame's ball reading is lost, so the seats see the last one
            again (a marker occluded for a frame). The three sensor fields say what the seats observe of the ball,
            as motion capture reports it: simulation only; 0 is exact.

    Raises:
        ConfigError: an unknown ball; a ``frame_duration`` that is not a whole number (>= 1) of timesteps, or an
            ``actuation_delay`` that is negative or not a whole number of them; ``max_frames`` < 1; a goal off the
            tray; a ``capture_radius`` or ``capture_speed`` that is not > 0; or a sensor field out of its range.
    """

    # Tray.
    tray_size: float = 0.50
    wall_height: float = 0.04
    border_thickness: float = 0.02
    inner_wall_thickness: float = 0.01
    inner_opening: float = 0.09
    inner_walls: tuple[Segment, ...] | None = None

    # Goal: the hole and the rule for the ball to count as in it.
    goal_position: Point = (0.17, -0.14)
    goal_radius: float = 0.025
    capture_radius: float = 0.025
    capture_speed: float = 0.4

    # Ball.
    ball: str = "hollow"
    ball_radius: float = 0.03
    ball_density: float = 1180.0
    shell_thickness: float = 0.002
    friction: tuple[float, float, float] = (0.5, 5e-4, 5e-4)
    impratio: float = 5.0

    # Starts.
    start_positions: tuple[Point, ...] | None = None

    # Drive and timing.
    limits: TrayLimits = field(default_factory=TrayLimits)
    frame_duration: float = 0.2
    timestep: float = 0.01
    actuation_delay: float = 0.0

    # Rules.
    max_frames: int = 200
    goal_reward: float = 10.0
    step_reward: float = -1.0
    human_gain: float = 2.0

    # Sensing (simulation only).
    sensor_position_noise: float = 0.0
    sensor_velocity_noise: float = 0.0
    sensor_dropout: float = 0.0

    def __post_init__(self) -> None:
        if self.ball not in BALLS:
            raise ConfigError(f"MazeConfig.ball must be one of {BALLS}, got {self.ball!r}")
        steps = self.frame_duration / self.timestep
        if abs(steps - round(steps)) > 1e-9 or round(steps) < 1:
            raise ConfigError(
                f"frame_duration ({self.frame_duration} s) must be a whole number of timesteps ({self.timestep} s)"
            )
        delay_steps = self.actuation_delay / self.timestep
        if self.actuation_delay < 0 or abs(delay_steps - round(delay_steps)) > 1e-9:
            raise ConfigError(
                f"actuation_delay ({self.actuation_delay} s) must be a non-negative whole "
                f"number of timesteps ({self.timestep} s)"
            )
        if self.max_frames < 1:
            raise ConfigError(f"max_frames must be at least 1, got {self.max_frames}")
        half = self.half_size
        gx, gy = self.goal_position
        if max(abs(gx), abs(gy)) + self.goal_radius > half:
            raise ConfigError(f"goal {self.goal_position} with radius {self.goal_radius} is off the tray")
        if self.capture_radius <= 0 or self.capture_speed <= 0:
            raise ConfigError("capture_radius and capture_speed must be positive")
        for name in ("sensor_position_noise", "sensor_velocity_noise"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"MazeConfig.{name} must be a finite number >= 0, got {value}")
        if not 0 <= self.sensor_dropout < 1:
            raise ConfigError(f"MazeConfig.sensor_dropout is a probability in [0, 1), got {self.sensor_dropout}")

    @property
    def senses_exactly(self) -> bool:
        """Whether the seats observe the true state (no sensor noise, no dropped frames)."""
        return not (self.sensor_position_noise or self.sensor_velocity_noise or self.sensor_dropout)

    @property
    def half_size(self) -> float:
        """m: half the tray's inner side (the walls' inner faces are at +-half_size)."""
        return self.tray_size / 2

    @property
    def steps_per_frame(self) -> int:
        """Physics steps in a control frame: ``frame_duration / timestep``."""
        return round(self.frame_duration / self.timestep)

    @property
    def delay_steps(self) -> int:
        """Physics steps of actuation delay: ``actuation_delay / timestep``."""
        return round(self.actuation_delay / self.timestep)

    @property
    def walls(self) -> tuple[Segment, ...]:
        """The inner walls as segments (x0, y0, x1, y1) in m: ``inner_walls``, or the paper's diagonal."""
        if self.inner_walls is not None:
            return self.inner_walls
        return diagonal_walls(self.half_size, self.inner_opening)

    @property
    def starts(self) -> tuple[Point, ...]:
        """The ball's start positions (m), used in turn: ``start_positions``, or the three corners."""
        if self.start_positions is not None:
            return self.start_positions
        return _corner_starts(self.half_size, self.ball_radius, self.inner_wall_thickness)

    @property
    def ball_mass(self) -> float:
        """kg: a solid sphere's, or the hollow ball's shell of ``shell_thickness``, at ``ball_density``."""
        r = self.ball_radius
        if self.ball == "solid":
            return self.ball_density * 4 / 3 * math.pi * r**3
        inner = r - self.shell_thickness
        return self.ball_density * 4 / 3 * math.pi * (r**3 - inner**3)

    def replace(self, **changes: Any) -> MazeConfig:
        """A copy with some fields changed (``limits`` may be given as a dict); the fields check their values.

        Args:
            **changes: ``MazeConfig`` fields; ``limits`` a ``TrayLimits`` or a dict of the ``TrayLimits`` fields to
                change.

        Returns:
            The new ``MazeConfig`` (this one is frozen, unchanged).

        Raises:
            ConfigError: a value a field refuses.
            TypeError: a name that is not a field.
        """
        limits = changes.get("limits")
        if isinstance(limits, dict):
            changes["limits"] = dataclasses.replace(self.limits, **limits)
        return dataclasses.replace(self, **changes)


# The named mazes, one table for the benchmark's tasks (``coplay.tasks``: ``maze-latency-v1``) and the presets
# (``latency``): each its name, version, description, and the MazeConfig fields that differ from the paper's game.
# Changing a task's numbers makes a new version, never a new meaning for an old name (tests/data/tasks_v1.json).
MAZES: tuple[tuple[str, int, str, dict[str, Any]], ...] = (
    ("maze-paper", 1, "the paper's game: 9 cm opening, goal near the lower right corner, exact sensing", {}),
    (
        "maze-authors",
        1,
        "the authors' code where it differs: the ball counts within 1 cm of the goal centre at any speed; "
        "the human P-gain is 5",
        {"capture_radius": 0.01, "capture_speed": math.inf, "human_gain": 5.0},
    ),
    (
        "maze-latency",
        1,
        "the paper's worst human-to-tray latency: every command acts 0.3 s late",
        {"actuation_delay": 0.3},
    ),  # fmt: skip
    (
        "maze-solid-ball",
        1,
        "a solid acrylic ball instead of the hollow one: it rolls about 16% faster",
        {"ball": "solid"},
    ),
    (
        "maze-sensor-noise",
        1,
        "the ball as motion capture reports it: 3 mm and 2 cm/s of white noise on its position and velocity, "
        "and 1 frame in 20 lost (the seats see the last reading again)",
        {"sensor_position_noise": 0.003, "sensor_velocity_noise": 0.02, "sensor_dropout": 0.05},
    ),
    ("maze-narrow", 1, "a 7.5 cm opening for the 6 cm ball, instead of 9 cm", {"inner_opening": 0.075}),
    (
        "maze-goal-corner",
        1,
        "the goal moved to the lower left corner of the goal side, beside the wall's far end",
        {"goal_position": (-0.06, -0.19)},
    ),
)

# A preset is a named maze by its short name (``latency`` for ``maze-latency``), at its latest version; a task id
# (``maze-latency-v1``) names a version. ``preset`` takes either.
PRESETS: dict[str, dict[str, Any]] = {name.removeprefix("maze-"): changes for name, _, _, changes in MAZES}
TASK_IDS: dict[str, dict[str, Any]] = {f"{name}-v{version}": changes for name, version, _, changes in MAZES}
MAZE_NAMES = (*PRESETS, *TASK_IDS)  # what --preset (or --task) takes


def preset(name: str, **overrides: Any) -> MazeConfig:
    """The named maze (a preset, ``latency``, or a task id, ``maze-latency-v1``), with any field overridden.

    Args:
        name: a name of ``MAZE_NAMES``.
        **overrides: ``MazeConfig`` fields to set over it (``limits`` as a dict of ``TrayLimits`` fields, too).

    Returns:
        The ``MazeConfig``.

    Raises:
        ConfigError: an unknown name (the message lists them), or a field ``MazeConfig`` refuses.

    Examples:
        >>> from coplay.core.config import preset
        >>> preset("latency").actuation_delay, preset("maze-latency-v1", max_frames=100).max_frames
        (0.3, 100)
    """
    fields = PRESETS.get(name, TASK_IDS.get(name))
    if fields is None:
        raise ConfigError(f"unknown preset {name!r}; known: {', '.join(MAZE_NAMES)}")
    return MazeConfig().replace(**{**fields, **overrides})


# -- MazeConfig as data: the one reader and writer (recordings, checkpoints, session files, fit-sim's TOML) ---------


def jsonable(value: Any) -> Any:
    """``value`` (a config's fields, a summary) as strict JSON can hold it: infinities and NaN as strings.

    Args:
        value: a float, a list or tuple, a dict, or anything else (returned as it is).

    Returns:
        The value with every non-finite float as ``"inf"``, ``"-inf"`` or ``"nan"``, tuples as lists, dicts
            and lists rebuilt.
    """
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)  # "inf": strict JSON has no infinity
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    return value


def config_to_dict(config: MazeConfig) -> dict[str, Any]:
    """``config`` as plain data (JSON-ready): every field, ``limits`` as a nested dict.

    Args:
        config: the maze.

    Returns:
        Every field by name (``jsonable``: tuples as lists, infinities as strings); ``config_from_dict`` reads it
            back.
    """
    return jsonable(dataclasses.asdict(config))


def config_from_dict(data: Mapping[str, Any], where: str = "") -> MazeConfig:
    """The ``MazeConfig`` of ``data`` (``config_to_dict``'s, or any of its fields: the rest are the defaults).

    Lists become tuples and "inf"/"nan" strings numbers again. ``where`` starts the message of the
    ``ConfigError`` raised for a field MazeConfig (or TrayLimits, under ``limits``) does not have, or a value
    it refuses.

    Args:
        data: ``MazeConfig`` fields by name (``limits`` a table of ``TrayLimits`` fields); any left out take
            their defaults.
        where: what the data is (a file, a field), to start the error's message.

    Returns:
        The ``MazeConfig``.

    Raises:
        ConfigError: ``data`` or its ``limits`` not a mapping, a field that ``MazeConfig`` (or ``TrayLimits``)
            does not have, or a value it refuses.
    """

    def restore(value: Any) -> Any:
        if isinstance(value, str) and value in ("inf", "-inf", "nan"):
            return float(value)
        if isinstance(value, list):
            return tuple(restore(v) for v in value)
        return value

    prefix = f"{where}: " if where else ""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{prefix}a maze config is a table of MazeConfig fields, not {type(data).__name__}")
    limits = data.get("limits", {})
    if not isinstance(limits, Mapping):
        raise ConfigError(f"{prefix}limits is a table of TrayLimits fields, not {type(limits).__name__}")
    unknown = sorted(set(data) - {f.name for f in dataclasses.fields(MazeConfig)})
    unknown += [f"limits.{k}" for k in sorted(set(limits) - {f.name for f in dataclasses.fields(TrayLimits)})]
    if unknown:
        raise ConfigError(f"{prefix}unknown MazeConfig field(s) {unknown}")
    values = {k: restore(v) for k, v in data.items() if k != "limits"}
    try:
        return MazeConfig(limits=TrayLimits(**{k: restore(v) for k, v in limits.items()}), **values)
    except (TypeError, ValueError) as error:
        raise ConfigError(f"{prefix}not a valid MazeConfig ({error})") from None


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


def config_to_toml(config: MazeConfig, header: Iterable[str] = ()) -> str:
    """``config`` as TOML, headed by ``header`` as comments: every field (None ones left out: their default),
    ``limits`` as a table. ``config_from_dict(tomllib.loads(text))`` reads it back.

    Args:
        config: the maze.
        header: lines for the comment at the top (``#`` alone for an empty one).

    Returns:
        The TOML text, ending in a newline.
    """
    lines = [f"# {line}" if line else "#" for line in header]
    values = dataclasses.asdict(config)
    limits = values.pop("limits")
    for name, value in values.items():
        if value is not None:
            lines.append(f"{name} = {_toml_value(value)}")
    lines.append("")
    lines.append("[limits]")
    lines += [f"{name} = {_toml_value(value)}" for name, value in limits.items()]
    return "\n".join(lines) + "\n"
