"""RealTray's logic as behaviour, in simulated time: state from mocap, limits, tracking loss, stops, reset.

The plant is a MuJoCo tray (tests/standins/sim_lab.py) seen through a fake
mocap and moved through a fake robot, in one process. The same tray behind
the real protocol clients and servers is tested on loopback elsewhere.
"""

import math

import numpy as np
import pytest

from coplay.core.config import MazeConfig, preset
from coplay.env import MazeEnv
from coplay.hardware.calibration import Calibration, CalibrationError, tray_angles
from coplay.hardware.real_tray import RealTray, TrayFault
from coplay.physics.tray import PHI, tray_rotation
from coplay.play import run_trials
from coplay.play.recording import Recorder, load
from partners import make_partner
from partners.optitrack import OptiTrackHuman
from tests.standins.sim_lab import BALL, FakeMocap, FakeRobot, SimLab, VirtualTime, identity_calibration


def lab(start=(-0.15, 0.15), **calibration):
    sim = SimLab(start=start)
    time = VirtualTime(sim)
    robot, mocap = FakeRobot(sim), FakeMocap(sim, time)
    tray = RealTray(robot, mocap, identity_calibration(**calibration), now=time.now, sleep=time.sleep)
    return sim, time, robot, mocap, tray


def test_tray_angles_invert_the_hinges_rotation():
    for theta, phi in ((0.0, 0.0), (0.08, -0.03), (-0.1, 0.1)):
        assert tray_angles(tray_rotation(theta, phi)) == pytest.approx((theta, phi), abs=1e-12)


def test_reset_rolls_the_ball_to_each_start_corner_and_levels_the_tray():
    sim, time, robot, _, tray = lab(start=(0.0, 0.2))
    for corner in MazeConfig().starts:
        state = tray.reset(np.array([*corner, 0, 0, 0, 0, 0, 0]))
        truth = sim.truth()
        assert np.hypot(*(truth[:2] - corner)) < 0.03, f"ball at {truth[:2]}, asked for {corner}"
        assert np.abs(truth[4:6]).max() < 2e-3 and np.abs(state[:2] - truth[:2]).max() < 1e-6
        assert robot.log[-1] == ("stop",)
    assert time.now() < 3 * 30, "each reset settles well inside its timeout"


def test_state_comes_from_mocap_and_commands_are_cut_at_the_angle_limit():
    sim, _, robot, _, tray = lab()
    tray.reset(np.array([-0.15, 0.15, 0, 0, 0, 0, 0, 0]))
    limit = tray.config.limits.max_angle
    limited = []
    # 0.25 rad/s on theta would pass the limit in the second frame: the governor stops it there. (0.3 rad/s is cut
    # in the first: held a frame and the watchdog's period, then stopped, a ramp up and a lag's stop would pass it.)
    for _ in range(6):
        result = tray.apply(0.25, -0.2)
        truth = sim.truth()
        assert result.fault is None
        assert np.abs(np.asarray(result.state)[[0, 1, 4, 5]] - truth[[0, 1, 4, 5]]).max() < 1e-6
        assert abs(truth[4]) <= limit + 1e-3 and abs(truth[5]) <= limit + 1e-3
        limited.append(result.limited[0])
    assert limited[0] is False and limited[-1] is True, "cut once the tray nears its limit"
    assert sim.truth()[4] == pytest.approx(limit, abs=2e-3), "it comes to rest at the limit"
    assert result.applied[0] == pytest.approx(0.0, abs=0.05)
    result = tray.apply(-0.3, 0.0)
    assert np.asarray(result.state)[6] == pytest.approx(sim.truth()[6], abs=0.08), "filtered rate follows the truth"
    assert ("kick",) in robot.log, "the watchdog is fed while a frame runs"


def test_tracking_loss_stops_the_robot_within_a_frame_and_ends_the_trial_with_its_reason():
    sim, time, robot, mocap, tray = lab()
    env = MazeEnv(backend=tray)
    env.reset(options={"start_corner": 0})
    env.step({"tilt_x": np.array([0.3], np.float32), "tilt_y": np.array([0.3], np.float32)})

    lose_at = time.now() + 0.05  # in the middle of the next frame
    original = time.sleep

    def sleep_and_lose(dt):
        original(dt)
        if time.now() >= lose_at:
            mocap.lost.add(BALL)

    time.sleep = sleep_and_lose
    tray._sleep = tray.clock.sleep = sleep_and_lose
    started = time.now()
    _, _, terminated, truncated, infos = env.step(
        {"tilt_x": np.array([0.3], np.float32), "tilt_y": np.array([0.3], np.float32)}
    )
    assert truncated["tilt_x"] and not terminated["tilt_x"] and not env.agents
    assert infos["tilt_x"]["fault"] and env.truncation_reason == "tracking_lost"
    assert robot.log[-1] == ("stop",) and sim.rates == (0.0, 0.0)
    assert time.now() - started < 0.2 and time.now() - lose_at <= tray.clock.poll_interval + 1e-9
    (event,) = infos["tilt_x"]["safety_events"]
    assert event["kind"] == "tracking_lost" and f"body {BALL}" in event["detail"] and event["time"] > 0


def test_a_protective_stop_ends_the_trial_and_is_never_cleared():
    sim, _, robot, _, tray = lab()
    env = MazeEnv(backend=tray)
    env.reset(options={"start_corner": 0})
    robot.stopped = "protective_stop"
    *_, truncated, infos = env.step({"tilt_x": np.array([0.5], np.float32), "tilt_y": np.array([0.0], np.float32)})
    assert truncated["tilt_y"] and infos["tilt_y"]["fault"] and env.truncation_reason == "protective_stop"
    assert all(entry[0] != "speed" or entry[1:] == (0.0, 0.0) for entry in robot.log[-2:])
    with pytest.raises(TrayFault, match="an operator must clear it"):
        env.reset(options={"start_corner": 1})
    assert robot.stopped == "protective_stop"


def test_a_whole_recorded_trial_with_the_rules_code_on_the_real_tray(tmp_path):
    sim, time, robot, mocap, tray = lab()
    env = MazeEnv(backend=tray)
    players = {seat: make_partner("scripted:expert", seat=seat) for seat in ("tilt_x", "tilt_y")}
    recorder = Recorder(tmp_path / "session", config=env.config, partners=players)
    results = run_trials(env, players, 3, recorder=recorder, seed=1)
    assert sum(r.success for r in results) >= 2, [r.score for r in results]
    recording = load(tmp_path / "session")
    assert [t.entry["score"] for t in recording.trials] == [r.score for r in results]
    assert all(t.entry["safety_events"] == [] for t in recording.trials)
    for trial in recording.trials:  # every frame's latency (mocap to command) and lateness, recorded
        timing = np.array(trial.entry["frame_timing"])
        assert timing.shape == (trial.entry["frames"], 3) and (timing[:, 1:] >= -1e-6).all()


def test_optitrack_human_steers_by_the_handheld_tilt_through_the_p_law():
    sim, time, robot, mocap, tray = lab()
    human = OptiTrackHuman(mocap, identity_calibration(), k_p=2.0)
    human.reset("tilt_y")
    sim.handheld["tilt_y"] = 0.06
    observation = np.zeros(8, np.float32)
    observation[PHI] = 0.01
    assert human.act(observation)[0] == pytest.approx(2.0 * (0.06 - 0.01))
    assert human.step_info()["intent"] == pytest.approx(0.06)
    mocap.lost.add(4)
    assert human.act(observation)[0] == 0.0 and "not tracked" in human.step_info()["tracking_lost"]
    with pytest.raises(ValueError, match="no handheld tray is calibrated for tilt_x"):
        OptiTrackHuman(mocap, identity_calibration(handheld_bodies={"tilt_y": 4})).reset("tilt_x")


def test_calibration_round_trips_and_refuses_bad_files(tmp_path):
    calibration = identity_calibration(goal_position=(0.16, -0.13), yaw=0.1)
    path = calibration.save(tmp_path / "lab.json")
    again = Calibration.load(path)
    assert again.to_dict() == calibration.to_dict()
    tray = RealTray(FakeRobot(SimLab()), None, again)
    assert tray.config.goal_position == (0.16, -0.13), "the measured goal is the one the rules use"
    data = calibration.to_dict()
    for broken, message in (
        ({**data, "version": 9}, "calibration version 9"),
        ({**data, "format": "other"}, "not a coplay lab calibration"),
        ({**data, "body_to_tray": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}, "body_to_tray is not a rotation"),
    ):
        with pytest.raises((CalibrationError, ValueError), match=message):
            Calibration.from_dict(broken, "lab.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(CalibrationError, match="bad.json: not a calibration file"):
        Calibration.load(tmp_path / "bad.json")


def test_a_tray_measured_past_its_limits_is_stopped_and_the_trial_ends():
    sim, time, robot, _, tray = lab()
    tray.reset(np.array([-0.15, 0.15, 0, 0, 0, 0, 0, 0]))
    sim.tray.data.qpos[0] = 0.125  # as if the mount were calibrated wrong: the tray went past the limit
    time.t += 0.1  # a new mocap frame sees it (later than 20 ms: a jump of 0.125 rad in 20 ms is no tray's)
    result = tray.apply(0.0, 0.0)
    assert result.fault == "limit_exceeded" and "theta = 0.125" in result.events[0]["detail"]
    assert robot.log[-1] == ("stop",)


def test_protocol_steps_that_replay_seeds_record_side_by_side_and_a_resume_replays_a_cut_trial(tmp_path):
    from coplay.play.recording import RecordingError
    from trainers.protocol import parse_protocol
    from trainers.runner import ProtocolRun, RunHooks
    from trainers.sac import SACTrainer

    protocol = parse_protocol({"name": "two-tests", "steps": [{"kind": "test", "trials": 1}] * 2})
    env = MazeEnv(config=MazeConfig(max_frames=10))
    seats = {"tilt_x": SACTrainer(), "tilt_y": make_partner("scripted:expert", seat="tilt_y")}
    recorder = Recorder(tmp_path / "rec", config=env.config, partners=seats)
    ProtocolRun(protocol, seats, env=env, hooks=RunHooks(recorder=lambda _: recorder), progress=False).run()
    assert [t.entry["step"] for t in load(tmp_path / "rec").trials] == [0, 1], "the same seeds, in two steps"

    again = Recorder(tmp_path / "rec", config=env.config, partners=seats, append=True)
    with pytest.raises(RecordingError, match="already holds trial 0 of a run with seed"):
        again.begin_trial(seed=recorder._summary["seed"], run_trial=0, start_corner=0, step=1)
    again.allow_replay(lambda seed, trial, step: step == 1)
    again.begin_trial(seed=recorder._summary["seed"], run_trial=0, start_corner=0, step=1)


def test_the_live_humans_gain_is_the_mazes_unless_the_session_sets_one():
    calibration = identity_calibration()
    assert OptiTrackHuman(None, calibration).k_p == MazeConfig().human_gain == 2.0
    assert OptiTrackHuman(None, calibration, config=preset("authors")).k_p == 5.0
    assert OptiTrackHuman(None, calibration, k_p=3.0, config=preset("authors")).k_p == 3.0
    with pytest.raises(ValueError, match="k_p must be > 0"):
        OptiTrackHuman(None, calibration, config=MazeConfig(human_gain=math.nan))
