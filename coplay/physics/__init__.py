"""Tray backends: the protocol, the MuJoCo simulation and its MJCF builder."""

from coplay.physics.mjcf import build_mjcf
from coplay.physics.mujoco_tray import MujocoTray
from coplay.physics.tray import (
    PHI,
    PHI_DOT,
    STATE_NAMES,
    STATE_UNITS,
    THETA,
    THETA_DOT,
    X_DOT,
    Y_DOT,
    FrameResult,
    Tray,
    X,
    Y,
)

__all__ = [
    "PHI",
    "PHI_DOT",
    "STATE_NAMES",
    "STATE_UNITS",
    "THETA",
    "THETA_DOT",
    "X",
    "X_DOT",
    "Y",
    "Y_DOT",
    "FrameResult",
    "MujocoTray",
    "Tray",
    "build_mjcf",
]
