"""Tray backends: the protocol, the MuJoCo simulation and its MJCF builder."""

from coplay.physics.mjcf import build_mjcf
from coplay.physics.mujoco_tray import MujocoTray
from coplay.physics.tray import STATE_NAMES, STATE_UNITS, FrameResult, Tray

__all__ = ["STATE_NAMES", "STATE_UNITS", "FrameResult", "MujocoTray", "Tray", "build_mjcf"]
