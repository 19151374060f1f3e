"""Where the tray, the ball, the goal and the handheld trays are, as mocap sees them: the calibration file.

Frames (all right-handed, z up, after the mocap's ``AxisMap``):

- world: the mocap's frame, mapped to z up;
- body: the tray's rigid body as Motive defines it (its axes are arbitrary);
- tray: origin at the centre of the floor's top, x and y along the tray's
  axes, the frame ``MazeEnv`` works in. At level it is the world frame turned
  by ``yaw`` about z. Tilted, it is ``R_world_tray = Rx(theta) Ry(phi)``
  relative to level, as in the simulated tray.

``coplay lab calibrate`` measures it (tray level, ball at the centre, then in
the goal; each handheld tray held level) and writes it as JSON.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from coplay.core.errors import CoplayError
from coplay.core.files import read_text, write_atomic

CALIBRATION_FORMAT = "coplay-lab-calibration"
CALIBRATION_VERSION = 1


class CalibrationError(CoplayError, ValueError):
    """A calibration file that is missing, corrupt, foreign or of another version."""


def tray_angles(relative: np.ndarray) -> tuple[float, float]:
    """(theta, phi) of a rotation relative to level, read as Rx(theta) Ry(phi) (``tray_rotation``'s inverse)."""
    theta = math.asin(max(-1.0, min(1.0, float(relative[2, 1]))))
    phi = math.atan2(-float(relative[2, 0]), float(relative[2, 2]))
    return theta, phi


def rotation_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def check_rotation(name: str, matrix: Any) -> np.ndarray:
    """``matrix`` as a 3x3 float array; ValueError naming ``name`` unless it is a proper rotation."""
    m = np.asarray(matrix, dtype=float)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise ValueError(f"{name} must be a finite 3x3 rotation matrix, got shape {m.shape}")
    if not np.allclose(m @ m.T, np.eye(3), atol=1e-6) or not np.isclose(np.linalg.det(m), 1.0, atol=1e-6):
        raise ValueError(f"{name} is not a rotation (orthonormal with determinant +1): {m.tolist()}")
    return m


@dataclass(frozen=True)
class Calibration:
    """The lab's geometry. Body ids are Motive's rigid-body ids; vectors in metres."""

    tray_body: int
    ball_body: int
    handheld_bodies: dict[str, int]  # seat -> the handheld tray a human steers it with
    body_to_tray: np.ndarray  # R such that R_world_tray = R_world_body @ R
    centre_in_body: np.ndarray  # the tray frame's origin in the body's frame
    yaw: float = 0.0  # the tray's x axis at level, from the world's x, about z
    goal_position: tuple[float, float] | None = None  # measured, in the tray frame
    handheld_zero: dict[str, np.ndarray] = field(default_factory=dict)  # seat -> R_world_handheld held level
    axes: dict[str, Any] = field(default_factory=dict)  # the mocap AxisMap, as AxisMap.to_dict() gives it
    mount: dict[str, Any] = field(default_factory=dict)  # the robot's TrayMount, as TrayMount.to_dict() gives it
    notes: str = ""

    def __post_init__(self) -> None:
        check_rotation("body_to_tray", self.body_to_tray)
        if np.asarray(self.centre_in_body).shape != (3,):
            raise ValueError(f"centre_in_body must be 3 numbers, got {self.centre_in_body!r}")
        for seat, zero in self.handheld_zero.items():
            check_rotation(f"handheld_zero[{seat}]", zero)

    @property
    def level(self) -> np.ndarray:
        """R_world_tray with the tray level."""
        return rotation_z(self.yaw)

    def tray_pose(self, body_position: np.ndarray, body_rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(origin, R_world_tray) of the tray frame from the tray body's pose in the world."""
        rotation = np.asarray(body_rotation) @ self.body_to_tray
        return np.asarray(body_position) + np.asarray(body_rotation) @ self.centre_in_body, rotation

    def handheld_angle(self, seat: str, rotation: np.ndarray) -> float:
        """The handheld tray's tilt for ``seat``'s axis (theta for tilt_x, phi for tilt_y), from its level hold."""
        if seat not in self.handheld_zero:
            raise CalibrationError(f"no handheld zero calibrated for {seat}: run `coplay lab calibrate` with it")
        # The tilt since the level hold, in the tray's level axes: the human steers the big tray's axes.
        relative = self.level.T @ (np.asarray(rotation) @ self.handheld_zero[seat].T) @ self.level
        theta, phi = tray_angles(relative)
        return theta if seat == "tilt_x" else phi

    # -- the file -------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "format": CALIBRATION_FORMAT,
            "version": CALIBRATION_VERSION,
            "tray_body": self.tray_body,
            "ball_body": self.ball_body,
            "handheld_bodies": dict(self.handheld_bodies),
            "body_to_tray": np.asarray(self.body_to_tray).tolist(),
            "centre_in_body": np.asarray(self.centre_in_body).tolist(),
            "yaw": self.yaw,
            "goal_position": None if self.goal_position is None else list(self.goal_position),
            "handheld_zero": {seat: np.asarray(r).tolist() for seat, r in self.handheld_zero.items()},
            "axes": self.axes,
            "mount": self.mount,
            "notes": self.notes,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "<calibration>") -> Calibration:
        if not isinstance(data, Mapping) or data.get("format") != CALIBRATION_FORMAT:
            raise CalibrationError(f"{source}: not a coplay lab calibration (format {CALIBRATION_FORMAT!r})")
        if data.get("version") != CALIBRATION_VERSION:
            raise CalibrationError(
                f"{source}: calibration version {data.get('version')!r}; this coplay reads {CALIBRATION_VERSION}"
            )
        try:
            return cls(
                tray_body=int(data["tray_body"]), ball_body=int(data["ball_body"]),
                handheld_bodies={str(k): int(v) for k, v in data["handheld_bodies"].items()},
                body_to_tray=np.array(data["body_to_tray"], dtype=float),
                centre_in_body=np.array(data["centre_in_body"], dtype=float), yaw=float(data.get("yaw", 0.0)),
                goal_position=None if data.get("goal_position") is None else tuple(data["goal_position"]),
                handheld_zero={k: np.array(v, dtype=float) for k, v in data.get("handheld_zero", {}).items()},
                axes=dict(data.get("axes", {})), mount=dict(data.get("mount", {})), notes=str(data.get("notes", "")),
            )  # fmt: skip
        except (KeyError, TypeError, ValueError) as error:
            raise CalibrationError(f"{source}: damaged calibration ({type(error).__name__}: {error})") from None

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        return write_atomic(path, json.dumps(self.to_dict(), indent=1))

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        path = Path(path)
        data = read_text(path, "calibration file", json.loads, corrupt=(json.JSONDecodeError,),
                         problem="not a calibration file", error=CalibrationError)  # fmt: skip
        return cls.from_dict(data, str(path))
