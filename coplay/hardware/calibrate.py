"""``coplay lab calibrate``: measure the calibration from mocap, one prompt at a time.

1. The tray level (the robot at its home pose) and the ball at its centre:
   the tray frame (the body's pose turned by ``yaw``) and its origin (the
   ball's centre, a ball radius down).
2. The ball in the goal hole: the goal's position in the tray frame.
3. Each handheld tray held level: its zero.

Each reading averages ``samples`` mocap frames of the bodies, and any body
lost during it fails the step with the mocap's reason. The robot's mount
(the tray's axes in the robot's base frame) is read from the TCP's pose at
level when a robot is given: the tray is taken to be mounted square on the
tool flange, with ``centre_offset`` from the TCP to the tray's centre.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from coplay.clock.timing import DEFAULT_TIMING, LabTiming
from coplay.core.config import MazeConfig
from coplay.hardware.calibration import Calibration, rotation_z

SKIPPED = 5  # frames dropped after Enter: they may have left Motive before the operator pressed it


def _mean_pose(mocap: Any, body: int, samples: int, frame_wait: float) -> tuple[np.ndarray, np.ndarray]:
    """Position and rotation of ``body`` averaged over ``samples`` fresh frames (rotation re-orthonormalised), each
    waited for up to ``frame_wait`` s."""
    positions, rotations, last = [], [], None
    for k in range(SKIPPED + samples):
        frame = mocap.wait_for_frame(frame_wait, after=last)
        last = frame.frame_number
        pose = mocap.require(body)
        if k >= SKIPPED:
            positions.append(pose.position)
            rotations.append(pose.rotation)
    u, _, vt = np.linalg.svd(np.mean(rotations, axis=0))
    return np.mean(positions, axis=0), u @ vt


def rotation_vector_matrix(vector: Sequence[float]) -> np.ndarray:
    """The rotation matrix of a UR rotation vector (axis times angle, rad)."""
    v = np.asarray(vector, dtype=float)
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.eye(3)
    k = v / angle
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * cross + (1 - np.cos(angle)) * cross @ cross


def calibrate(
    mocap: Any,
    *,
    tray_body: int,
    ball_body: int,
    handheld_bodies: Mapping[str, int],
    yaw: float = 0.0,
    ask: Callable[[str], Any] | None = None,
    samples: int = 60,
    config: MazeConfig | None = None,
    tcp_pose: Sequence[float] | None = None,
    centre_offset: Sequence[float] = (0.0, 0.0, 0.0),
    axes: Mapping[str, Any] | None = None,
    timing: LabTiming = DEFAULT_TIMING,
) -> Calibration:
    """Walk the operator through the steps (``ask``, by default ``input``, shows each prompt and waits; each frame
    averaged is waited for up to ``timing.frame_wait``)."""
    ask = ask or input  # looked up now, not when the module was imported
    ball_radius = (config or MazeConfig()).ball_radius
    wait = timing.frame_wait
    ask("Level the tray and put the ball at its centre, then press Enter ")
    body_position, body_rotation = _mean_pose(mocap, tray_body, samples, wait)
    ball, _ = _mean_pose(mocap, ball_body, samples, wait)
    level = rotation_z(yaw)
    origin = ball - level @ np.array([0.0, 0.0, ball_radius])
    body_to_tray = body_rotation.T @ level
    centre_in_body = body_rotation.T @ (origin - body_position)
    ask("Put the ball in the goal hole, then press Enter ")
    ball, _ = _mean_pose(mocap, ball_body, samples, wait)
    goal = level.T @ (ball - origin)
    zeros = {}
    for seat, body in handheld_bodies.items():
        ask(f"Hold the handheld tray for {seat} level, then press Enter ")
        zeros[seat] = _mean_pose(mocap, body, samples, wait)[1]
    mount: dict[str, Any] = {}
    if tcp_pose is not None:
        from coplay.hardware.robot import TrayMount

        mount = TrayMount(rotation_vector_matrix(tcp_pose[3:6]), np.asarray(centre_offset, dtype=float)).to_dict()
    return Calibration(
        tray_body=tray_body, ball_body=ball_body, handheld_bodies=dict(handheld_bodies), body_to_tray=body_to_tray,
        centre_in_body=centre_in_body, yaw=yaw, goal_position=(float(goal[0]), float(goal[1])), handheld_zero=zeros,
        axes=dict(axes or {}), mount=mount,
    )  # fmt: skip
