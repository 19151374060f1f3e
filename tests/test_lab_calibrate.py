"""coplay lab calibrate: the calibration measured through the real natnet client from a Motive stand-in."""

import json

import numpy as np
import pytest

from coplay.cli import main
from coplay.hardware.calibration import Calibration
from coplay.hardware.mocap import AxisMap
from tests.standins.motive import Body, MotiveStandIn, Scene

# Motive is Y-up: the tray 1.0 m up, turned 30 degrees about Motive's y (coplay's z) as its body frame.
HALF = np.sin(np.radians(15)), np.cos(np.radians(15))
TRAY = Body(1, (0.2, 1.0, -0.1), (0.0, HALF[0], 0.0, HALF[1]))
BALL_AT_CENTRE = (0.2, 1.03, -0.1)  # a ball radius above the floor's centre
HANDHELD = Body(4, (0.8, 1.2, 0.3), (0.1, 0.0, 0.0, np.sqrt(0.99)))


@pytest.mark.timeout(60)
def test_calibrate_measures_the_tray_frame_goal_and_handheld_zero(tmp_path, monkeypatch):
    scene = Scene(bodies=(TRAY, Body(2, BALL_AT_CENTRE), HANDHELD))
    with MotiveStandIn((3, 0), multicast=False, ports=(0, 0), scene=scene) as standin:
        prompts = []

        def enter(prompt):
            prompts.append(prompt)
            if "goal" in prompt:  # the operator moves the ball into the goal: 17 cm along x, 14 cm back on y
                standin.set_body(2, position=(0.2 + 0.17, 1.03 - 0.01, -0.1 + 0.14))

        monkeypatch.setattr("builtins.input", enter)
        ports = standin.client_kwargs()
        argv = ["lab", "calibrate", "--unicast", "--command-port", str(ports["command_port"]), "--data-port",
                str(ports["data_port"]), "--tray-body", "1", "--ball-body", "2", "--handheld", "tilt_y=4"]  # fmt: skip
        assert main([*argv, "-o", str(tmp_path / "lab.json")]) == 0
    assert len(prompts) == 3 and "level" in prompts[0].lower() and "tilt_y" in prompts[2]
    calibration = Calibration.load(tmp_path / "lab.json")
    axes = AxisMap.from_dict(calibration.axes)
    assert calibration.goal_position == pytest.approx((0.17, -0.14), abs=1e-4), "Motive's -z is the tray's +y"
    body_position = axes.position(TRAY.position)
    body_rotation = axes.rotation(TRAY.quaternion)
    origin, rotation = calibration.tray_pose(body_position, body_rotation)
    assert origin == pytest.approx(axes.position((0.2, 1.0, -0.1)), abs=1e-5), "a ball radius below the ball"
    assert rotation == pytest.approx(np.eye(3), abs=1e-6), "at level the tray frame is the world's (yaw 0)"
    hand = axes.rotation(HANDHELD.quaternion)
    assert calibration.handheld_angle("tilt_y", hand) == pytest.approx(0.0, abs=1e-6), "its level hold is its zero"
    assert json.loads((tmp_path / "lab.json").read_text())["format"] == "coplay-lab-calibration"


def test_calibrate_refuses_a_bad_handheld_item(capsys):
    assert main(["lab", "calibrate", "--tray-body", "1", "--ball-body", "2", "--handheld", "tilt_y:4", "-o", "x"]) == 2
    assert "--handheld takes SEAT=ID" in capsys.readouterr().err
