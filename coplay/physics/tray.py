"""The Tray protocol: the seam between the game's rules and what moves the tray.

``MazeEnv`` asks a Tray to apply one control frame of rotational velocity
commands and to report the state; ``MujocoTray`` simulates it and a real robot
backend drives a UR10. The state is always, in SI units and the tray's frame,
``[x, y, x_dot, y_dot, theta, phi, theta_dot, phi_dot]``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

from coplay.core.config import MazeConfig

if TYPE_CHECKING:
    import mujoco

STATE_NAMES = ("x", "y", "x_dot", "y_dot", "theta", "phi", "theta_dot", "phi_dot")
STATE_UNITS = ("m", "m", "m/s", "m/s", "rad", "rad", "rad/s", "rad/s")
# Where each of those numbers is in a state or an observation: ``state[THETA]``, not ``state[4]``.
X, Y, X_DOT, Y_DOT, THETA, PHI, THETA_DOT, PHI_DOT = range(len(STATE_NAMES))


class FrameResult(NamedTuple):
    """What one control frame did."""

    state: Sequence[float] | np.ndarray  # the 8 numbers of the state at the frame's end
    in_goal: bool  # the ball reached the goal during the frame
    # The rate commands (rad/s) the tray carried out at the frame's end, after the
    # limits, theta then phi, and whether the limits changed them. With an actuation
    # delay these are an earlier frame's commands.
    applied: tuple[float, float]
    limited: tuple[bool, bool]
    # A real tray can end a trial on its own: "tracking_lost", "protective_stop", ... (the
    # trial is truncated with that reason). A simulated one never does.
    fault: str | None = None
    # Safety events during the frame, each a dict with at least "time", "kind" and "detail".
    events: tuple[dict[str, Any], ...] = ()
    # A real-time frame's timing: mocap exposure to command sent, and how late the frame ended (s).
    timing: tuple[float, float] | None = None


def tray_rotation(theta: float, phi: float) -> np.ndarray:
    """Rotation of the tray frame in the world: Rx(theta) @ Ry(phi), the hinges' order."""
    ct, st, cp, sp = math.cos(theta), math.sin(theta), math.cos(phi), math.sin(phi)
    return np.array([[cp, 0.0, sp], [st * sp, ct, -st * cp], [-ct * sp, st, ct * cp]])


def captured(config: MazeConfig, x: Any, y: Any, x_dot: Any, y_dot: Any) -> Any:
    """The capture rule: ball centre within the capture radius of the goal, slower than the capture speed.

    Floats (a bool), or arrays of N worlds (a bool array). Squares, not ``hypot``: the same bits for floats and
    arrays (``coplay.physics.numbers``).
    """
    gx, gy = config.goal_position
    dx, dy, radius, speed = x - gx, y - gy, config.capture_radius, config.capture_speed
    return (dx * dx + dy * dy < radius * radius) & (x_dot * x_dot + y_dot * y_dot < speed * speed)


@runtime_checkable
class Tray(Protocol):
    """A tray that can be reset to a state and driven one control frame at a time."""

    config: MazeConfig

    def check_state(self, state: np.ndarray) -> None:
        """Raise ValueError, naming the problem, unless the tray can start from ``state``."""
        ...

    def reset(self, state: np.ndarray) -> np.ndarray:
        """Put ball and tray in ``state`` (8 numbers) and return the state as it is then."""
        ...

    def apply(self, theta_rate: float, phi_rate: float) -> FrameResult:
        """Command the two axes' rotational velocities (rad/s) for one control frame."""
        ...

    def state(self) -> np.ndarray:
        """The current state (8,) float64."""
        ...

    def end_trial(self) -> None:
        """The trial is over: a real tray stops and holds still here; a simulated one does nothing."""
        ...

    def scene(self) -> tuple[mujoco.MjModel, mujoco.MjData] | None:
        """The MuJoCo model and data that draw the tray (for rendering), or None if there is nothing to draw."""
        ...

    def close(self) -> None:
        """Release whatever the backend holds."""
        ...
