"""A whole lab session in twin mode on loopback: the real ur_rtde and natnet clients, stand-in servers, one sim.

A scripted persona holds the human's seat through its handheld tray in the
Motive stand-in; a SAC agent learns in the other seat through the UR
stand-in. Trials are shortened to 25 frames (5 s) to keep the test short.
"""

import numpy as np
import pytest

from coplay.hardware.cues import Silent
from coplay.hardware.mocap import AxisMap
from coplay.hardware.robot import TrayMount
from coplay.hardware.session import LabSession, SessionConfig
from coplay.recording import load
from tests.standins.motive import MotiveStandIn
from tests.standins.sim_lab import identity_calibration
from tests.standins.twin import TwinPlant, TwinScene, shared_state
from tests.standins.ur_controller import URControllerStandIn

PROTOCOL = """name = "lab-test"
start = "untrained"
buffer_size = 1000
repeat = 2

[[steps]]
kind = "train"
trials = 2
updates_per_trial = 20
rest = true
"""


class Crash(Exception):
    pass


@pytest.fixture
def twin():
    memory = shared_state()
    try:
        with URControllerStandIn(plant_factory=TwinPlant(memory.name)) as ur:
            with MotiveStandIn((3, 0), multicast=False, ports=(0, 0), scene=TwinScene(memory.name)) as motive:
                yield ur, motive
    finally:
        memory.close()
        memory.unlink()


def session_config(tmp_path, motive) -> SessionConfig:
    calibration = identity_calibration(axes=AxisMap.y_up().to_dict(), mount=TrayMount.identity().to_dict())
    calibration.save(tmp_path / "lab.json")
    (tmp_path / "protocol.toml").write_text(PROTOCOL)
    ports = motive.client_kwargs()
    return SessionConfig.parse(
        {
            "participant": "twin-expert", "human_seat": "tilt_y", "protocol": str(tmp_path / "protocol.toml"),
            "calibration": "lab.json", "robot": {"host": "127.0.0.1"},
            "mocap": {"server": "127.0.0.1", "local": "127.0.0.1", "multicast": False,
                      "command_port": ports["command_port"], "data_port": ports["data_port"], "max_age": 0.2},
            "maze": {"max_frames": 25},
        },
        "session.toml", base=tmp_path,
    )  # fmt: skip


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_lab_session_in_twin_mode_learns_records_and_resumes_after_a_crash(tmp_path, twin):
    ur, motive = twin
    config = session_config(tmp_path, motive)
    out = tmp_path / "session"
    rests, cue = [], Silent()
    crashed = {"after": 3}

    def crash_after_third(row):
        original(row)
        if row["trial"] + 1 == crashed["after"]:
            raise Crash("the lab PC fell over")

    session = LabSession(config, out, cue=cue, on_rest=rests.append, progress=False)
    original = session._trial_end
    session._trial_end = crash_after_third
    with pytest.raises(Crash):
        session.run()
    assert "speedStop" in ur.commands() and "stopScript" in ur.commands(), "the robot was stopped on the way out"
    before = load(out / "recording")
    assert len(before.trials) == 3 and all(t.complete for t in before.trials)

    resumed = LabSession(config, out, cue=cue, on_rest=rests.append, progress=False)
    history = resumed.run(resume=True)
    train = [r for r in history if r["kind"] == "train"]
    assert [r["trial"] for r in train] == [0, 1, 2, 3], "it went on at the next trial"
    assert rests == [0], "one rest, after the first block (in the crashed run), none after the last"
    assert cue.log.count("countdown") == 4 and cue.log.count("end") == 4
    updates = [r["agent_updates"] for r in train]
    assert updates == sorted(updates) and updates[-1] >= 4 * 20, "it learned between trials"

    recording = load(out / "recording")
    assert len(recording.trials) == 4 and [t.entry["score"] for t in recording.trials] == [r["score"] for r in train]
    assert [t.index for t in recording.trials[:3]] == [t.index for t in before.trials], "nothing recorded was lost"
    assert recording.manifest["participant"] == "twin-expert"
    frames = recording.frames()
    assert len(frames) == sum(r["frames"] for r in train)
    assert frames["intent_tilt_y"].notna().all(), "the human's handheld angle is recorded as intent"
    assert np.abs(frames["theta"]).max() <= 0.1 + 2e-3 and np.abs(frames["phi"]).max() <= 0.1 + 2e-3
    for trial in recording.trials:
        timing = np.array(trial.entry["frame_timing"])
        assert len(timing) == trial.entry["frames"] and np.median(timing[:, 1]) < 50, "latency under 50 ms"
    summary = resumed.summary
    assert summary["trials"] == 4 and summary["overruns"] <= 2


@pytest.mark.timeout(120)
def test_tracking_loss_in_twin_mode_stops_the_robot_and_ends_the_trial(tmp_path, twin):
    ur, motive = twin
    config = session_config(tmp_path, motive)
    session = LabSession(config, tmp_path / "session", cue=Silent(), on_rest=lambda step: None, progress=False)
    original_end = session._trial_end

    def lose_the_ball(trial):  # occluded as the trial starts ...
        motive.set_body(2, tracking_valid=False)

    def find_it_again(row):  # ... and back before the next reset rolls it
        original_end(row)
        motive.set_body(2, tracking_valid=True)

    session._trial_start, session._trial_end = lose_the_ball, find_it_again
    history = session.run()
    assert [r["score"] for r in history] == [0, 0, 0, 0] and all(r["frames"] <= 2 for r in history)
    recording = load(tmp_path / "session" / "recording")
    reasons = [t.to_pandas()["truncation_reason"].iloc[-1] for t in recording.trials]
    assert reasons == ["tracking_lost"] * 4
    (event, *_) = recording.trials[0].entry["safety_events"]
    assert event["kind"] == "tracking_lost" and "body 2" in event["detail"]
    commands = ur.commands()
    assert commands.count("speedStop") >= 4, "stopped at every loss"
