"""The lab's drivers: the UR10 that holds the tray, OptiTrack Motive that watches it, and the real tray on both.

- ``mocap``: ``OptiTrackMocap``, Motive's rigid bodies through NatNet in coplay's axes (``AxisMap``), and the
  refusals ``TrackingLost``, ``BadMeasurement``, ``MocapFailed``, ``MocapUnreachable``, ``MocapTimeout``;
- ``robot``: ``URRobot``, the UR10 through ur_rtde turning the tray about its centre (``TrayMount``), and
  ``RobotStopped``, ``RobotLost``, ``RobotUnreachable``, ``BadCommand``;
- ``real_tray``: ``RealTray``, the ``Tray`` backend of the lab (the state from mocap, the governor, finite or stop),
  and ``TrayFault``;
- ``governor``: ``Governor``, the rates the real tray may send, for every drive of ``DriveBand`` (between the
  simulation's lag and speedL's ramp);
- ``realtime``: ``RealtimeTray``, that tray run by a process of its own (``LabSpec``), and ``RealtimeFailed``;
- ``calibration``: the lab's geometry (``Calibration``); ``calibrate``: the steps of ``coplay lab calibrate``
  (``calibrate.calibrate``);
- ``cues``: the beeps a session plays.

The clock they keep and their timing are ``coplay.clock``'s; the lab session (``coplay lab run``) is
``coplay.lab``'s.

Each name is imported from its module on first use: ``import coplay.hardware`` loads neither natnet nor ur_rtde
(``OptiTrackMocap`` needs natnet, ``URRobot.connect`` ur_rtde).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from coplay.core.lazy import lazy_exports

if TYPE_CHECKING:
    from coplay.hardware.calibration import Calibration, CalibrationError
    from coplay.hardware.cues import Bell, Silent, WavCue, make_cue
    from coplay.hardware.governor import DriveBand, Governor
    from coplay.hardware.mocap import (
        AxisMap,
        BadMeasurement,
        BodyPose,
        Frame,
        MocapFailed,
        MocapTimeout,
        MocapUnreachable,
        OptiTrackMocap,
        TrackingLost,
    )
    from coplay.hardware.real_tray import RealTray, StateEstimator, TrayFault
    from coplay.hardware.realtime import LabSpec, RealtimeFailed, RealtimeTray
    from coplay.hardware.robot import (
        BadCommand,
        RobotLost,
        RobotStatus,
        RobotStopped,
        RobotUnreachable,
        TrayMount,
        URRobot,
    )

# Which module holds each public name (``calibrate`` is left out: it names the module).
_MODULES = {
    "calibration": ("Calibration", "CalibrationError"),
    "cues": ("Bell", "Silent", "WavCue", "make_cue"),
    "governor": ("DriveBand", "Governor"),
    "mocap": (
        "AxisMap",
        "BadMeasurement",
        "BodyPose",
        "Frame",
        "MocapFailed",
        "MocapTimeout",
        "MocapUnreachable",
        "OptiTrackMocap",
        "TrackingLost",
    ),
    "real_tray": ("RealTray", "StateEstimator", "TrayFault"),
    "realtime": ("LabSpec", "RealtimeFailed", "RealtimeTray"),
    "robot": ("BadCommand", "RobotLost", "RobotStatus", "RobotStopped", "RobotUnreachable", "TrayMount", "URRobot"),
}

__all__ = [
    "AxisMap",
    "BadCommand",
    "BadMeasurement",
    "Bell",
    "BodyPose",
    "Calibration",
    "CalibrationError",
    "DriveBand",
    "Frame",
    "Governor",
    "LabSpec",
    "MocapFailed",
    "MocapTimeout",
    "MocapUnreachable",
    "OptiTrackMocap",
    "RealTray",
    "RealtimeFailed",
    "RealtimeTray",
    "RobotLost",
    "RobotStatus",
    "RobotStopped",
    "RobotUnreachable",
    "Silent",
    "StateEstimator",
    "TrackingLost",
    "TrayFault",
    "TrayMount",
    "URRobot",
    "WavCue",
    "make_cue",
]


__getattr__, __dir__ = lazy_exports(__name__, _MODULES)
