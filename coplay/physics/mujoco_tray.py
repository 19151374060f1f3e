"""MujocoTray: the Tray simulated in MuJoCo."""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import mujoco
import numpy as np

from coplay.core.config import MazeConfig
from coplay.physics.drive import rest_angle
from coplay.physics.limits import safe_rate
from coplay.physics.mjcf import build_mjcf
from coplay.physics.numbers import FLOATS, Numbers
from coplay.physics.tray import (
    PHI,
    PHI_DOT,
    STATE_NAMES,
    THETA,
    THETA_DOT,
    X_DOT,
    Y_DOT,
    FrameResult,
    X,
    Y,
    captured,
    tray_rotation,
)

# Bound on the ball's in-plane acceleration relative to the tray (m/s^2): gravity
# on the steepest tilt (~1.3), plus the Euler and Coriolis terms of the tray's own
# rotation (~3), rounded up. It only decides how often the goal is checked within
# a frame; a larger value is safe, only slower.
BALL_ACCEL_BOUND = 6.0

# Fastest ball a state given to reset may have (m/s): the walls are validated to 3 m/s
# (benchmarks/physics_validation.py) and the observation space bounds speeds at 3.
MAX_START_SPEED = 2.0

# Positions in qpos / qvel (fixed by the MJCF: two hinges, then the ball's free joint).
_THETA, _PHI, _BALL_POS, _BALL_QUAT = 0, 1, slice(2, 5), slice(5, 9)
_BALL_LINVEL, _BALL_ANGVEL = slice(2, 5), slice(5, 8)


class MujocoTray:
    """The maze simulated in MuJoCo: ``apply`` advances one control frame."""

    def __init__(
        self, config: MazeConfig | None = None, *, render_size: int = 480, model: mujoco.MjModel | None = None
    ) -> None:
        """``model``: one built from this ``config`` by another ``MujocoTray``, to share (MuJoCo only reads it)."""
        self.config = config = config or MazeConfig()
        self.model = (
            model if model is not None else mujoco.MjModel.from_xml_string(build_mjcf(config, render_size=render_size))
        )
        self.data = mujoco.MjData(self.model)
        self._n = config.steps_per_frame
        self._dt = config.timestep
        self._limits = config.limits
        self._late, self._early_steps = divmod(config.delay_steps, self._n)
        # Commands of the last frames, oldest first, so a delay can reach back.
        self._commands: deque[tuple[float, float]] = deque(maxlen=self._late + 2)
        self._state: list[float] = [0.0] * 8
        # With trace_every = k > 0, each apply() keeps the state every k physics steps in ``trace``, as
        # (seconds into the frame, state): a live view streams them (coplay serve). The physics is the same.
        self.trace_every = 0
        self.trace: list[tuple[float, list[float]]] = []
        self._traced_steps = 0
        self.reset(np.array([*config.starts[0], 0, 0, 0, 0, 0, 0], dtype=np.float64))

    # -- state ---------------------------------------------------------------

    def _read(self) -> list[float]:
        """The state in the tray frame, from MuJoCo's qpos and qvel."""
        # Python floats: arithmetic on them is several times faster than on numpy scalars.
        return tray_frame(*self.data.qpos[:5].tolist(), *self.data.qvel[:5].tolist())

    def state(self) -> np.ndarray:
        return np.array(self._state)

    def _in_goal(self, s: list[float]) -> bool:
        return captured(self.config, s[X], s[Y], s[X_DOT], s[Y_DOT])

    # -- Tray protocol ---------------------------------------------------------

    def reset(self, state: np.ndarray, *, check: bool = True) -> np.ndarray:
        """Place ball and tray in ``state``; the ball rolls without slipping, the tray has the given rates.

        ``check=False`` skips ``check_state``, for physics tests that start where play cannot.
        """
        s = np.asarray(state, dtype=np.float64)
        if check:
            self.check_state(s)
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[:], d.qvel[:], d.ctrl[:] = start_pose(self.config, s)
        mujoco.mj_forward(m, d)
        self._commands.clear()
        self._commands.extend([(float(s[THETA_DOT]), float(s[PHI_DOT]))] * (self._late + 2))  # the deque's maxlen
        self._state = self._read()
        return self.state()

    def check_state(self, s: np.ndarray) -> None:
        """Raise ValueError unless ``s`` is a state the tray can start from (``check_start``)."""
        check_start(self.config, s)

    def apply(self, theta_rate: float, phi_rate: float) -> FrameResult:
        # With a delay of q frames and e steps, the first e steps still carry the
        # command of frame k-q-1 and the rest that of frame k-q.
        self._commands.append((theta_rate, phi_rate))
        if self.trace_every:
            self.trace, self._traced_steps = [], 0
        if self._early_steps:
            result = self._segment(self._commands[-2 - self._late], self._early_steps)
            if result.in_goal:
                return result
        return self._segment(self._commands[-1 - self._late], self._n - self._early_steps)

    def _segment(self, command: tuple[float, float], steps: int) -> FrameResult:
        """Hold ``command`` (after the limits) for ``steps`` physics steps, watching the goal."""
        s, lim, duration = self._state, self._limits, steps * self._dt
        ut = safe_rate(s[THETA], s[THETA_DOT], command[0], duration, lim)
        up = safe_rate(s[PHI], s[PHI_DOT], command[1], duration, lim)
        m, d = self.model, self.data
        d.ctrl[0], d.ctrl[1] = ut, up
        in_goal = False
        while steps:
            # One call for the whole segment while the goal is out of reach; near it,
            # shorter calls, down to single steps, so no passage over the hole is missed.
            n = min(steps, max(1, steps_clear_of_goal(self.config, s[X], s[Y], s[X_DOT], s[Y_DOT])))
            if self.trace_every:  # stop at the next traced step too (mj_step's nstep is a loop of single steps)
                n = min(n, self.trace_every - self._traced_steps % self.trace_every)
            mujoco.mj_step(m, d, nstep=n)
            s = self._read()
            steps -= n
            if self.trace_every:
                self._traced_steps += n
                if self._traced_steps % self.trace_every == 0:
                    self.trace.append((self._traced_steps * self._dt, s))
            if self._in_goal(s):
                in_goal = True
                break
        self._state = s
        return FrameResult(s, in_goal, (ut, up), (ut != command[0], up != command[1]))

    def end_trial(self) -> None:
        """Nothing to do: a simulated tray has no robot to stop."""

    def scene(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        return self.model, self.data

    def close(self) -> None:
        pass


def check_start(config: MazeConfig, s: np.ndarray) -> None:
    """Raise ValueError, naming what is wrong, unless ``s`` is a state a simulated tray of ``config`` can start from."""
    if s.shape != (8,) or not np.all(np.isfinite(s)):
        raise ValueError(f"a tray state is 8 finite numbers {STATE_NAMES}, got {s!r}")
    cfg, lim = config, config.limits
    x, y = float(s[X]), float(s[Y])
    room = cfg.half_size - cfg.ball_radius + 1e-9
    if abs(x) > room or abs(y) > room:
        raise ValueError(f"ball at ({x:.4f}, {y:.4f}) m is outside the tray (|x|, |y| <= {room:.4f})")
    for wall in cfg.walls:
        if _wall_distance(x, y, wall, cfg.inner_wall_thickness) < cfg.ball_radius - 1e-9:
            raise ValueError(f"ball at ({x:.4f}, {y:.4f}) m overlaps the inner wall {wall}")
    speed = math.hypot(s[X_DOT], s[Y_DOT])
    if speed > MAX_START_SPEED:
        raise ValueError(f"ball speed {speed:.3f} m/s is above the {MAX_START_SPEED} m/s a start may have")
    for name, value, top in (
        ("theta", s[THETA], lim.max_angle),
        ("phi", s[PHI], lim.max_angle),
        ("theta_dot", s[THETA_DOT], lim.max_rate),
        ("phi_dot", s[PHI_DOT], lim.max_rate),
    ):
        if abs(value) > top + 1e-12:
            raise ValueError(f"{name} = {float(value):.4f} is beyond its limit +-{top}")
    for name, angle, rate in (("theta", s[THETA], s[THETA_DOT]), ("phi", s[PHI], s[PHI_DOT])):
        rest = rest_angle(angle, rate, lim.response_time)
        if abs(rest) > lim.max_angle + 1e-12:
            raise ValueError(
                f"{name} = {float(angle):.4f} rad turning at {float(rate):.4f} rad/s would come to rest at "
                f"{float(rest):.4f}, beyond the limit +-{lim.max_angle}: the drive could not stop in time"
            )


def tray_frame(
    theta: Any, phi: Any, px: Any, py: Any, pz: Any, wt: Any, wp: Any, vx: Any, vy: Any, vz: Any,
    numbers: Numbers = FLOATS,
) -> list[Any]:  # fmt: skip
    """The state (``STATE_NAMES``) in the tray frame, from MuJoCo's first five qpos and qvel.

    Floats of one world, or with ``numbers=ARRAYS`` arrays of N worlds (``BatchTray``): the same numbers.
    """
    ct, st, cp, sp = numbers.cos(theta), numbers.sin(theta), numbers.cos(phi), numbers.sin(phi)
    # Velocity relative to the tray: subtract the tray's spin at the ball, w x p,
    # with w = theta_dot * x + phi_dot * Rx(theta) y.
    wx, wy, wz = wt, wp * ct, wp * st
    rx = vx - (wy * pz - wz * py)
    ry = vy - (wz * px - wx * pz)
    rz = vz - (wx * py - wy * px)
    # Rotate world vectors into the tray frame: R^T with R = Rx(theta) Ry(phi).
    a, b, c = cp, st * sp, -ct * sp
    return [
        a * px + b * py + c * pz,
        ct * py + st * pz,
        a * rx + b * ry + c * rz,
        ct * ry + st * rz,
        theta,
        phi,
        wt,
        wp,
    ]


def steps_clear_of_goal(config: MazeConfig, x: Any, y: Any, x_dot: Any, y_dot: Any, numbers: Numbers = FLOATS) -> Any:
    """Physics steps the ball surely needs before it could meet the capture rule (an int, or int64s of N worlds).

    Conservative advancement: with speed v and at most BALL_ACCEL_BOUND, the
    ball covers v t + A t^2 / 2 in t seconds, so it cannot reach the capture
    disc sooner than the t that equals its distance to it (0 steps once inside it, and for a state that is not
    finite).
    """
    gx, gy = config.goal_position
    dx, dy = x - gx, y - gy
    gap = numbers.maximum(numbers.sqrt(dx * dx + dy * dy) - config.capture_radius, 0.0)
    v, a = numbers.sqrt(x_dot * x_dot + y_dot * y_dot), BALL_ACCEL_BOUND
    t = (numbers.sqrt(v * v + 2 * a * gap) - v) / a
    # A state that is not finite (a simulation gone wrong) is watched at every step: 0, not an error or garbage;
    # and the count is capped far above any frame's steps, where an int64 would overflow.
    return numbers.whole(numbers.minimum(numbers.where(numbers.isfinite(t), t, 0.0) / config.timestep, 1e9))


def start_pose(config: MazeConfig, state: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
    """MuJoCo's qpos, qvel and ctrl for a tray ``state``: the ball rolls without slipping, the tray has its rates.

    Written over ``mj_resetData``'s defaults by ``MujocoTray.reset`` and ``BatchTray.reset`` alike.
    """
    x, y, xd, yd, theta, phi, wt, wp = (float(v) for v in state)
    rot = tray_rotation(theta, phi)
    r = config.ball_radius
    pos = rot @ np.array([x, y, r])
    spin = np.array([wt, wp * math.cos(theta), wp * math.sin(theta)])
    qpos, qvel = np.zeros(9), np.zeros(8)
    qpos[_THETA], qpos[_PHI] = theta, phi
    qpos[_BALL_POS] = pos
    qpos[_BALL_QUAT] = (1.0, 0.0, 0.0, 0.0)
    qvel[_THETA], qvel[_PHI] = wt, wp
    qvel[_BALL_LINVEL] = rot @ np.array([xd, yd, 0.0]) + np.cross(spin, pos)
    # Rolling without slipping; with the identity quaternion the body frame is the world frame.
    qvel[_BALL_ANGVEL] = rot @ np.array([-yd / r, xd / r, 0.0]) + spin
    return qpos, qvel, (wt, wp)


def _wall_distance(px: float, py: float, wall: tuple[float, float, float, float], thickness: float) -> float:
    """Distance (m) from a point to a wall: a box of the given thickness along the segment, square ends."""
    x0, y0, x1, y1 = wall
    length = math.hypot(x1 - x0, y1 - y0)
    ux, uy = (x1 - x0) / length, (y1 - y0) / length
    cx, cy = px - (x0 + x1) / 2, py - (y0 + y1) / 2
    along, across = abs(cx * ux + cy * uy) - length / 2, abs(-cx * uy + cy * ux) - thickness / 2
    return math.hypot(max(along, 0.0), max(across, 0.0))
