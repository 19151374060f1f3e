"""MazeEnv: the collaborative maze as a PettingZoo parallel environment.

Two seats, one per tray axis: ``tilt_x`` commands theta (rotation about the
tray's x axis; the robot's agent in the paper), ``tilt_y`` commands phi (about
y; the human). Both observe the full state and share the reward. The rules
(docs/spec.md, "The game") live here; what moves the tray is a ``Tray`` backend.
"""

from __future__ import annotations

import math
import warnings
from typing import Any, NamedTuple, NotRequired, TypedDict

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

import coplay.core.gl  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from coplay.core.config import MazeConfig
from coplay.core.config import preset as named_preset
from coplay.core.errors import ConfigError
from coplay.physics.mjcf import angle_bound
from coplay.physics.mujoco_tray import MujocoTray
from coplay.physics.numbers import FLOATS, Numbers
from coplay.physics.tray import STATE_NAMES, FrameResult, Tray

SEATS = ("tilt_x", "tilt_y")
# No reachable ball speed comes near this (m/s): rolling the whole diagonal of a
# fully tilted tray gives about 1 m/s (0.94 measured under bang-bang play, see
# benchmarks/physics_validation.py).
SPEED_BOUND = 3.0


class SeatInfo(TypedDict):
    """A seat's ``info`` from ``MazeEnv.reset`` and ``MazeEnv.step`` (both seats get equal copies).

    Each key here is a number or a bool, and every reset and step gives them all: TorchRL's
    ``PettingZooWrapper`` builds its specs from the infos as they are, and has none for None, a string or a
    dict. Why a trial was truncated, as a name, is ``MazeEnv.truncation_reason``. A real tray adds
    ``safety_events``, and a real-time one ``timing``.
    """

    frame: int  # control frames played in this trial so far
    score: int  # the paper's score: max_frames minus the frames used on success, else 0
    success: bool
    start_corner: int  # index into the config's starts; -1 for a trial started from a given state
    fault: bool  # a real tray ended (truncated) the trial on its own; MazeEnv.truncation_reason names why
    # Per seat, as the recording's columns are named:
    action_clipped_tilt_x: bool  # the action lay outside [-1, 1]
    action_clipped_tilt_y: bool
    rate_limited_tilt_x: bool  # the tray's limits changed the commanded rate
    rate_limited_tilt_y: bool
    applied_rate_tilt_x: float  # the rate (rad/s) the tray carried out
    applied_rate_tilt_y: float
    timing: NotRequired[dict[str, float]]  # a real-time frame's "latency_ms" and "late_ms"
    safety_events: NotRequired[list[dict[str, Any]]]  # a real tray's safety events in the trial so far


def check_seat(seat: str) -> str:
    """``seat`` if it is one of the two seats; ``ConfigError`` (a ``ValueError``) naming it otherwise."""
    if seat not in SEATS:
        raise ConfigError(f"unknown seat {seat!r}; the seats are {list(SEATS)}")
    return seat


def other_seat(seat: str) -> str:
    """The seat that is not ``seat``."""
    return SEATS[1 - SEATS.index(check_seat(seat))]


class MazeEnv(ParallelEnv):
    """The paper's two-player maze, as a PettingZoo ``ParallelEnv``. See ``coplay.core.config.MazeConfig`` for
    every number.

    Args:
        config: the maze (default ``MazeConfig()``, the paper's).
        render_mode: ``"rgb_array"`` (a top-down picture, headless) or ``"human"`` (MuJoCo's viewer), or None.
        preset: a named maze instead of ``config``: a preset (``"latency"``) or a task id (``"maze-latency-v1"``).
        backend: the ``Tray`` that carries out the commands (default: a ``MujocoTray`` of the config; the lab's
            ``RealTray`` brings its own config).
        render_size: the picture's side, pixels.

    Raises:
        ValueError: both a config and a preset, a backend with either, or an unknown render mode.
        ConfigError: an unknown preset.
    """

    metadata: dict[str, Any] = {
        "name": "coplay_maze_v0",
        "render_modes": ["rgb_array", "human"],
        "render_fps": 5,  # one picture per 200 ms control frame
        "is_parallelizable": True,
    }

    def __init__(
        self,
        config: MazeConfig | None = None,
        render_mode: str | None = None,
        *,
        preset: str | None = None,
        backend: Tray | None = None,
        render_size: int = 480,
    ) -> None:
        if config is not None and preset is not None:
            raise ValueError("give either config or preset, not both")
        if backend is not None and (config is not None or preset is not None):
            raise ValueError("a backend brings its own config; do not also give config or preset")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        if backend is None:
            config = named_preset(preset) if preset is not None else (config or MazeConfig())
            backend = MujocoTray(config, render_size=render_size)
        self.tray: Tray = backend
        self.config = cfg = backend.config
        self.render_mode = render_mode
        self._render_size = render_size
        self._renderer: Any = None

        self.possible_agents = list(SEATS)
        self.agents: list[str] = []
        high = observation_bound(cfg)
        self._observation_space = spaces.Box(-high, high, dtype=np.float32)
        self._action_space = action_box()
        self._next_corner = 0
        self._frame = 0
        self._events: list[dict[str, Any]] = []  # safety events of the trial, from a real tray
        self._start_corner = -1
        self._truncation_reason: str | None = None
        self._obs = np.zeros(8, dtype=np.float32)
        self.np_random, _ = seeding.np_random(None)

    # -- spaces -----------------------------------------------------------------

    # The same space object every time, as PettingZoo asks (so seeding a space sticks).
    def observation_space(self, agent: str) -> spaces.Box:
        check_seat(agent)
        return self._observation_space

    def action_space(self, agent: str) -> spaces.Box:
        check_seat(agent)
        return self._action_space

    # -- episode ----------------------------------------------------------------

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, SeatInfo]]:
        """Start a trial. ``options``: ``start_corner`` (index into the config's starts)
        or ``state`` (8 numbers, SI units, tray frame); otherwise the next start in turn.
        A seed also restarts the turn of starts, so the same seed gives the same trial."""
        # Everything is checked before anything changes, so a bad reset leaves a running trial alone.
        start, corner = trial_start(self.config, options, seed, self._next_corner)
        self.tray.check_state(start)

        if seed is not None:
            self.np_random, _ = seeding.np_random(seed)
        if corner is not None:
            self._next_corner = (corner + 1) % len(self.config.starts)
        self._start_corner = -1 if corner is None else corner
        s = self.tray.reset(start)
        self._frame = 0
        self._truncation_reason = None
        self._events = []
        self.agents = list(SEATS)
        self._obs = self._sensed(s)
        info = self._info(False, (False, False), (False, False), (0.0, 0.0))
        return {seat: self._obs.copy() for seat in SEATS}, {seat: info.copy() for seat in SEATS}

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[dict[str, np.ndarray], dict[str, float], dict[str, bool], dict[str, bool], dict[str, SeatInfo]]:
        """Apply both seats' actions (each shape (1,), in [-1, 1]) for one control frame."""
        if not self.agents:
            raise RuntimeError("the trial is over (or never started): call reset() before step()")
        # Check everything before anything moves, so a bad action changes nothing.
        theta_cmd, theta_clipped = _action(actions, "tilt_x")
        phi_cmd, phi_clipped = _action(actions, "tilt_y")
        if len(actions) != 2:
            unknown = sorted(set(actions) - set(SEATS), key=str)
            raise ValueError(f"unknown seat(s) {unknown} in actions; the seats are {list(SEATS)}")

        result, success, truncated, obs, _ = self.advance(theta_cmd, phi_cmd)
        reward = trial_reward(success, self.config.goal_reward, self.config.step_reward)
        fault = result.fault is not None  # a fault always truncates: success needs no fault
        info = self._info(success, (theta_clipped, phi_clipped), result.limited, result.applied, fault)
        if truncated:
            self._truncation_reason = result.fault if fault else "time_limit"
        if result.timing is not None:
            info["timing"] = {"latency_ms": 1e3 * result.timing[0], "late_ms": 1e3 * result.timing[1]}
        if result.events:
            self._events.extend(result.events)
        if self._events:
            info["safety_events"] = list(self._events)  # the trial's so far: the recorder keeps the last
        if success or truncated:
            self.agents = []
            self.tray.end_trial()  # a real tray stops here, before any learner spends time on the trial
        return (
            {"tilt_x": obs.copy(), "tilt_y": obs.copy()},
            {"tilt_x": reward, "tilt_y": reward},
            {"tilt_x": success, "tilt_y": success},
            {"tilt_x": truncated, "tilt_y": truncated},
            {"tilt_x": info, "tilt_y": info.copy()},
        )

    def advance(self, theta_cmd: float, phi_cmd: float) -> Advance:
        """The rules of one control frame, for commands already checked and clipped to [-1, 1].

        ``step`` is this with the actions checked, the reward, the infos and the end of the trial around it;
        ``coplay.vector`` steps each of its worlds through this alone, and builds the rest for all worlds at once.
        The observation returned is the env's own: copy it before changing it.
        """
        cfg = self.config
        top = cfg.limits.max_rate
        result = self.tray.apply(theta_cmd * top, phi_cmd * top)
        self._frame += 1
        success, truncated = trial_end(result.in_goal, result.fault is not None, self._frame, cfg.max_frames)
        self._obs = self._sensed(result.state)
        return Advance(result, success, truncated, self._obs, self._frame)

    def _sensed(self, state: Any) -> np.ndarray:
        """What the seats observe of ``state``: itself, or with the config's sensor noise and dropped frames.

        The noise is drawn from ``np_random`` (so a seeded reset repeats it), the same draws every frame
        whether or not the frame is dropped, and the result is clipped into the observation space.
        """
        space = self._observation_space
        return sense(self.config, state, self._frame, self._obs, self.np_random, space.low, space.high)

    def _info(
        self,
        success: bool,
        clipped: tuple[bool, bool],
        limited: tuple[bool, bool],
        applied: tuple[float, float],
        fault: bool = False,
    ) -> SeatInfo:
        return seat_info(self._frame, self.config.max_frames, success, self._start_corner, fault, clipped, limited,
                         applied)  # fmt: skip

    @property
    def truncation_reason(self) -> str | None:
        """Why the trial was truncated: ``"time_limit"``, or a real tray's fault (``"tracking_lost"``, ...);
        None while it runs and once it ends any other way. A name, so it is here and not in the infos."""
        return self._truncation_reason

    def halt(self) -> None:
        """Stop a real tray where it is now (a trial cut short by an error); nothing to do in simulation."""
        self.tray.end_trial()

    def state(self) -> np.ndarray:
        """The global state: the same 8 numbers every seat observes (float32)."""
        return self._obs.copy()

    # -- rendering ----------------------------------------------------------------

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            warnings.warn("MazeEnv.render() called without a render_mode; pass render_mode='rgb_array'", stacklevel=2)
            return None
        scene = self.tray.scene()
        if scene is None:
            raise RuntimeError(f"{type(self.tray).__name__} has no MuJoCo model to render")
        model, data = scene
        from coplay.core.rendering import TopDownRenderer, Viewer

        if self._renderer is None:
            if self.render_mode == "rgb_array":
                self._renderer = TopDownRenderer(model, self._render_size)
            else:
                self._renderer = Viewer(model, data)
        if self.render_mode == "rgb_array":
            return self._renderer.render(data)
        self._renderer.render()
        return None

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self.tray.close()


class Advance(NamedTuple):
    """What one control frame did to a world (``MazeEnv.advance``)."""

    result: FrameResult  # the tray's
    success: bool  # the ball is in the goal: the trial ends
    truncated: bool  # the trial ends without it: its frames are up, or a real tray's fault
    observation: np.ndarray  # what both seats observe (the env's own array: copy it to keep it)
    frame: int  # frames played in the trial so far


def action_box() -> spaces.Box:
    """A seat's action space: its axis's command, one float32 in [-1, 1] (a new object: each env seeds its own)."""
    return spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)


def observation_bound(config: MazeConfig) -> np.ndarray:
    """The observation space's upper bound (the lower is its negative), 8 float32s: the tray's half size, the
    speed bound, the angle bound and just over the rate limit."""
    half, ang, rate = config.half_size, angle_bound(config), config.limits.max_rate * 1.01
    return np.array([half, half, SPEED_BOUND, SPEED_BOUND, ang, ang, rate, rate], dtype=np.float32)


def trial_start(
    config: MazeConfig, options: dict[str, Any] | None, seed: int | None, next_corner: int
) -> tuple[np.ndarray, int | None]:
    """Where a trial starts, from ``reset``'s options: the state (8 float64s) and its start corner (None for a
    given state). With neither option, the next corner in turn, or corner 0 after a seed.

    Raises:
        ValueError: both options, a state that is not 8 numbers, or a corner that is not an index of the starts.
    """
    options = dict(options or {})
    corner, state = options.pop("start_corner", None), options.pop("state", None)
    if options:
        warnings.warn(f"MazeEnv.reset ignores unknown options {sorted(options)}", stacklevel=3)
    starts = config.starts
    if corner is not None and state is not None:
        raise ValueError("give reset either options['start_corner'] or options['state'], not both")
    if state is not None:
        start = np.asarray(state, dtype=np.float64)
        if start.shape != (8,):
            raise ValueError(f"options['state'] must be 8 numbers {STATE_NAMES}, got shape {start.shape}")
        return start, None
    if corner is None:
        corner = 0 if seed is not None else next_corner
    if isinstance(corner, bool) or not isinstance(corner, (int, np.integer)) or not 0 <= corner < len(starts):
        raise ValueError(f"options['start_corner'] must be an int in [0, {len(starts)}), got {corner!r}")
    corner = int(corner)
    return np.array([*starts[corner], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]), corner


def sense(
    config: MazeConfig,
    state: Any,
    frame: int,
    last: np.ndarray,
    rng: np.random.Generator,
    low: np.ndarray,
    high: np.ndarray,
) -> np.ndarray:
    """What the seats observe of ``state`` (8 float32s): itself, or with the config's sensor noise and dropped frames.

    The noise is drawn from ``rng`` (so a seeded reset repeats it), the same draws every frame whether or not the
    frame is dropped; a dropped frame (never frame 0) shows the ball as ``last`` did. The result is clipped into
    [low, high], the observation space.
    """
    obs = np.array(state, dtype=np.float32)
    if config.senses_exactly:
        return obs
    lost, noise = rng.random(), rng.standard_normal(4)
    if frame > 0 and lost < config.sensor_dropout:
        obs[:4] = last[:4]  # the ball as it was last reported
    else:
        obs[:2] += config.sensor_position_noise * noise[:2]
        obs[2:4] += config.sensor_velocity_noise * noise[2:]
    return np.clip(obs, low, high)


def trial_end(in_goal: Any, fault: Any, frame: Any, max_frames: Any, numbers: Numbers = FLOATS) -> tuple[Any, Any]:
    """Whether a frame ends the trial: (success, truncated), bools of one world or, with ``numbers=ARRAYS``, of N.

    Success is the ball in the goal with no fault; otherwise the trial is truncated when its frames are up or a
    real tray faulted.
    """
    success = in_goal & numbers.logical_not(fault)
    return success, numbers.logical_not(success) & ((frame >= max_frames) | fault)


def trial_reward(success: Any, goal_reward: Any, step_reward: Any, numbers: Numbers = FLOATS) -> Any:
    """Each seat's reward for a frame: ``goal_reward`` on success, else ``step_reward`` (a config's floats, or
    arrays of N worlds' with ``numbers=ARRAYS``)."""
    return numbers.where(success, goal_reward, step_reward)


def seat_info(
    frame: Any,
    max_frames: Any,
    success: Any,
    start_corner: Any,
    fault: Any,
    clipped: tuple[Any, Any],
    limited: tuple[Any, Any],
    applied: tuple[Any, Any],
) -> SeatInfo:
    """A seat's info (``SeatInfo``), of one world (numbers) or of many (arrays over the worlds, which it keeps).

    ``clipped``, ``limited`` and ``applied`` are theta's and phi's: the action clipped into [-1, 1], the rate
    changed by the limits, the rate (rad/s) the tray carried out. ``MazeEnv`` and ``coplay.vector`` both build
    their infos here, so the keys are written once.
    """
    return {
        "frame": frame,
        "score": trial_score(max_frames, frame, success),
        "success": success,
        "start_corner": start_corner,
        "fault": fault,
        "action_clipped_tilt_x": clipped[0],
        "action_clipped_tilt_y": clipped[1],
        "rate_limited_tilt_x": limited[0],
        "rate_limited_tilt_y": limited[1],
        "applied_rate_tilt_x": applied[0],
        "applied_rate_tilt_y": applied[1],
    }


def trial_score(max_frames: Any, frames: Any, success: Any) -> Any:
    """The paper's score: max_frames minus the frames used on success, else 0 (ints, or int arrays for arrays)."""
    return (max_frames - frames) * success


def _action(actions: dict[str, Any], seat: str) -> tuple[float, bool]:
    """One seat's action out of ``step``'s dict, as ``check_action`` takes it; ValueError if there is none."""
    try:
        raw = actions[seat]
    except KeyError:
        raise ValueError(f"no action for seat {seat!r}; step() needs one for each of {list(SEATS)}") from None
    except (TypeError, IndexError):
        raise ValueError(f"actions must be a dict of seat -> action, got {type(actions).__name__}") from None
    return check_action(raw, seat)


def check_action(raw: Any, seat: str) -> tuple[float, bool]:
    """One seat's action as ``MazeEnv.step`` takes it: a float in [-1, 1], and whether it was clipped into it.

    Args:
        raw: the action, shape (1,) (an array, or anything ``numpy.asarray`` makes one of).
        seat: the seat it is for (named in the error).

    Returns:
        The command (float) and whether it was clipped into [-1, 1].

    Raises:
        ValueError: the action is not numeric, not of shape (1,), or not finite.
    """
    if type(raw) is not np.ndarray or raw.shape != (1,) or raw.dtype.kind != "f":
        # The slow path: anything but a float array of shape (1,) is converted or refused.
        try:
            raw = np.asarray(raw, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"action for seat {seat!r} is not numeric: {raw!r}") from None
        if raw.shape != (1,):
            raise ValueError(f"action for seat {seat!r} must have shape (1,), got shape {raw.shape}")
    value = float(raw[0])
    if not math.isfinite(value):
        raise ValueError(f"action for seat {seat!r} is {value}; actions must be finite")
    if value > 1.0:
        return 1.0, True
    if value < -1.0:
        return -1.0, True
    return value, False


def parallel_env(**kwargs: Any) -> MazeEnv:
    """PettingZoo-style constructor: ``coplay.parallel_env(preset="latency", render_mode="rgb_array")``.

    Args:
        **kwargs: ``MazeEnv``'s: ``config`` (a ``MazeConfig``) or ``preset`` (a name of ``coplay.PRESETS``),
            ``render_mode`` (``"rgb_array"`` or ``"human"``), ``render_size``, ``backend`` (a ``Tray``).

    Returns:
        A ``MazeEnv``.

    Raises:
        ValueError: both a config and a preset, a backend with either, or an unknown render mode.

    Examples:
        >>> import coplay
        >>> env = coplay.parallel_env(preset="latency")
        >>> env.possible_agents
        ['tilt_x', 'tilt_y']
        >>> env.config.actuation_delay  # s: the paper's worst-case human-to-tray latency
        0.3
    """
    return MazeEnv(**kwargs)
