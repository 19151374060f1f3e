"""A whole lab session in twin mode on loopback: the real ur_rtde and natnet clients, stand-in servers, one sim.

A scripted persona holds the human's seat through its handheld tray in the
Motive stand-in; a SAC agent learns in the other seat through the UR
stand-in. Trials are shortened to ``MAX_FRAMES`` frames (2 s) to keep the tests short, and the Motive stand-in
is started once for the module (each test gives it the scene of its own twin).
"""

import ctypes
import gc
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from coplay.core.config import MazeConfig
from coplay.hardware.cues import Silent
from coplay.hardware.mocap import AxisMap
from coplay.hardware.robot import TrayMount
from coplay.lab.session import LabSession, SessionConfig
from coplay.play.recording import load
from tests.standins.motive import MotiveStandIn
from tests.standins.sim_lab import identity_calibration
from tests.standins.twin import TwinPlant, TwinScene, shared_state
from tests.standins.ur_controller import URControllerStandIn

MAX_FRAMES = 10  # a trial's frames (2 s): each trial still has a middle, and a controller killed 1 s in dies in it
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


@pytest.fixture(scope="module")
def motive_server():
    """The Motive stand-in, started once for the module: its start (a spawned interpreter importing MuJoCo for
    the twin's scene) cost as much as a short test. It holds no state of the twin's own: ``twin`` gives it each
    test's new scene, which drops whatever a test changed (a body hidden)."""
    memory = shared_state()
    try:
        with MotiveStandIn((3, 0), multicast=False, ports=(0, 0), scene=TwinScene(memory.name)) as motive:
            yield motive
    finally:
        memory.close()
        memory.unlink()


@pytest.fixture
def twin(motive_server):
    """A fresh twin for each test: its own simulated lab in a new controller stand-in (the ball at its start,
    the tray level, a log of its own), seen through the module's Motive stand-in."""
    memory = shared_state()
    try:
        motive_server.set_scene(TwinScene(memory.name))
        # A free 127/8 address: the controller's ports are fixed, and another run may hold them on 127.0.0.1.
        with URControllerStandIn(host=None, plant_factory=TwinPlant(memory.name)) as ur:
            yield ur, motive_server
    finally:
        memory.close()
        memory.unlink()


@pytest.fixture
def no_figures(monkeypatch):
    """The run's figures left undrawn, where a test's property is not the finished session's folder: drawing them
    (matplotlib, after the last trial) cost more than the trials. The crash test still draws them."""
    from trainers.run_folder import RunFolder

    monkeypatch.setattr(RunFolder, "write_figures", lambda self, *args, **kwargs: None)


def session_config(tmp_path, ur, motive) -> SessionConfig:
    calibration = identity_calibration(axes=AxisMap.y_up().to_dict(), mount=TrayMount.identity().to_dict())
    calibration.save(tmp_path / "lab.json")
    (tmp_path / "protocol.toml").write_text(PROTOCOL)
    ports = motive.client_kwargs()
    return SessionConfig.parse(
        {
            "participant": "twin-expert", "human_seat": "tilt_y", "protocol": str(tmp_path / "protocol.toml"),
            "calibration": "lab.json", "robot": {"host": ur.host},
            "mocap": {"server": "127.0.0.1", "local": "127.0.0.1", "multicast": False,
                      "command_port": ports["command_port"], "data_port": ports["data_port"], "max_age": 0.2},
            "maze": {"max_frames": MAX_FRAMES},
        },
        "session.toml", base=tmp_path,
    )  # fmt: skip


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_lab_session_in_twin_mode_learns_records_and_resumes_after_a_crash(tmp_path, twin):
    ur, motive = twin
    config = session_config(tmp_path, ur, motive)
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
def test_tracking_loss_in_twin_mode_stops_the_robot_and_ends_the_trial(tmp_path, twin, no_figures):
    ur, motive = twin
    config = session_config(tmp_path, ur, motive)
    (tmp_path / "protocol.toml").write_text(PROTOCOL.replace("repeat = 2", "repeat = 1"))  # two trials, two losses
    session = LabSession(config, tmp_path / "session", cue=Silent(), on_rest=lambda step: None, progress=False)
    original_end = session._trial_end

    def lose_the_ball(trial):  # occluded as the trial starts ...
        motive.set_body(2, tracking_valid=False)

    def find_it_again(row):  # ... and back before the next reset rolls it
        original_end(row)
        motive.set_body(2, tracking_valid=True)

    session._trial_start, session._trial_end = lose_the_ball, find_it_again
    history = session.run()
    assert [r["score"] for r in history] == [0, 0] and all(r["frames"] <= 2 for r in history)
    recording = load(tmp_path / "session" / "recording")
    reasons = [t.to_pandas()["truncation_reason"].iloc[-1] for t in recording.trials]
    assert reasons == ["tracking_lost"] * 2
    (event, *_) = recording.trials[0].entry["safety_events"]
    assert event["kind"] == "tracking_lost" and "body 2" in event["detail"]
    commands = ur.commands()
    assert commands.count("speedStop") >= 2, "stopped at every loss"


def cpu_hog() -> subprocess.Popen:
    """A process that keeps one core busy until it is killed (by its PID)."""
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


class GilBursts:
    """A thread of the session's process that holds the interpreter in bursts of ``burst`` s while ``on`` is set,
    as torch's first compile or a large garbage collection does between trials.

    A burst is libc's ``usleep`` called through ``ctypes.PyDLL``, which keeps the GIL for the call, as a compiled
    extension's long call does: no other thread of this process runs until it ends, for exactly that long.
    """

    def __init__(self, burst: float = 0.3, gap: float = 0.05) -> None:
        self.burst, self.gap, self.held = burst, gap, []
        self.on, self.idle, self.done = threading.Event(), threading.Event(), threading.Event()
        self.idle.set()
        self._usleep = ctypes.PyDLL(None).usleep
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self.done.is_set():
            if not self.on.wait(0.05):
                continue
            self.idle.clear()
            began = time.perf_counter()
            self._usleep(int(self.burst * 1e6))
            self.held.append(time.perf_counter() - began)
            self.idle.set()
            time.sleep(self.gap)

    def pause(self) -> None:
        """Stop bursting; returns once no burst is running."""
        self.on.clear()
        self.idle.wait()

    def __enter__(self) -> "GilBursts":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.done.set()
        self.on.clear()
        self._thread.join()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_session_under_load_trips_no_watchdog_and_misses_no_frame(tmp_path, twin, monkeypatch, no_figures):
    """The other core busy, the interpreter held in 300 ms bursts while the session learns between trials, and a
    full garbage collection in the middle of every trial: the real-time process keeps the watchdog fed, and
    every frame's command arrives in time."""
    if os.geteuid() != 0:
        pytest.skip("the real-time process and the stand-ins run ahead of a CPU hog with root's priority only")
    from partners.optitrack import OptiTrackHuman

    act, collected = OptiTrackHuman.act, []

    def act_and_collect(self, observation):  # what Python does by itself when enough objects have piled up
        if len(collected) % 10 == 5:
            gc.collect()
        collected.append(1)
        return act(self, observation)

    monkeypatch.setattr(OptiTrackHuman, "act", act_and_collect)
    ur, motive = twin
    config = session_config(tmp_path, ur, motive)
    session = LabSession(config, tmp_path / "session", cue=Silent(), on_rest=lambda step: None, progress=False)
    hog = cpu_hog()
    try:
        with GilBursts() as bursts:
            original_start, original_end = session._trial_start, session._trial_end

            def trial_start(trial):
                bursts.pause()  # a trial's own frames are the session's: learning stalls come between them
                original_start(trial)

            def trial_end(row):
                original_end(row)
                bursts.on.set()

            session._trial_start, session._trial_end = trial_start, trial_end
            try:
                history = session.run()
            except Exception as error:  # say what the controller saw last: a watchdog trip names itself there
                raise AssertionError(f"the session failed; the controller's last events: {ur.log()[-12:]}") from error
    finally:
        hog.kill()
        hog.wait()
    assert len(bursts.held) >= 8 and min(bursts.held) >= 0.3, "the interpreter was held between trials"
    assert not [e for e in ur.log() if e["event"] == "watchdog"], "the controller's watchdog never tripped"
    assert session.summary["overruns"] == 0 and session.summary["realtime_nice"] < 0, session.summary
    recording = load(tmp_path / "session" / "recording")
    assert len(recording.trials) == len(history) == 4
    for trial in recording.trials:
        assert trial.entry["safety_events"] == [], "no command late, no fault"
        assert trial.entry["frames"] == MAX_FRAMES or trial.entry["score"] > 0, "every trial ran its frames"
        timing = np.array(trial.entry["frame_timing"])
        assert timing[:, 2].max() < 50, "no frame ended more than 50 ms late"


@pytest.mark.timeout(180)
def test_a_controller_killed_mid_trial_ends_it_as_robot_lost_and_coplay_lab_run_says_so(tmp_path, twin, capsys):
    ur, motive = twin
    config = session_config(tmp_path, ur, motive)
    (tmp_path / "protocol.toml").write_text(PROTOCOL.replace("rest = true", "rest = false"))
    session_file = tmp_path / "session.toml"
    ports = motive.client_kwargs()
    session_file.write_text(
        f'participant = "twin-expert"\nhuman_seat = "tilt_y"\nprotocol = "{tmp_path / "protocol.toml"}"\n'
        f'calibration = "lab.json"\n[robot]\nhost = "{ur.host}"\n[cue]\nkind = "none"\n'
        f"[maze]\nmax_frames = {MAX_FRAMES}\n"
        f'[mocap]\nserver = "127.0.0.1"\nlocal = "127.0.0.1"\nmulticast = false\n'
        f"command_port = {ports['command_port']}\ndata_port = {ports['data_port']}\nmax_age = 0.2\n"
    )
    assert config.participant == "twin-expert"
    from coplay.cli import main

    original = LabSession._trial_start

    def kill_the_controller_in_trial_two(self, trial):
        original(self, trial)
        if trial == 1:
            threading.Timer(1.0, ur.stop).start()

    LabSession._trial_start = kill_the_controller_in_trial_two
    try:
        code = main(["lab", "run", "--session", str(session_file), "--out", str(tmp_path / "out"), "--no-progress"])
    finally:
        LabSession._trial_start = original
    err = capsys.readouterr().err
    assert code == 2 and "coplay lab: stopped:" in err and "lost the connection" in err, err
    assert "Traceback" not in err
    recording = load(tmp_path / "out" / "recording")
    last = recording.trials[-1]
    assert last.to_pandas()["truncation_reason"].iloc[-1] == "robot_lost"
    assert [e["kind"] for e in last.entry["safety_events"]] == ["robot_lost"]
    assert "robot_lost" in (tmp_path / "out" / "lab.log").read_text()


@pytest.mark.timeout(120)
# The request after the death meets either the child's closed end (its exit already done: a broken pipe) or, sent
# while the child is still exiting, an end of file on the answer; both are the same death and say so.
@pytest.mark.parametrize("exit_done", [False, True], ids=["exiting", "exited"])
def test_a_real_time_process_that_dies_is_reported_and_the_controllers_watchdog_stops_the_robot(
    tmp_path, twin, exit_done
):
    import signal

    from coplay.hardware.realtime import RealtimeFailed, RealtimeTray

    ur, motive = twin
    with RealtimeTray(lab_spec(tmp_path, ur, motive)) as tray:
        assert tray.niceness is not None
        tray.reset(np.array([*MazeConfig().starts[0], 0, 0, 0, 0, 0, 0]))
        assert tray.apply(0.3, 0.0).fault is None
        assert np.linalg.norm(ur.state()["speed"]) > 0, "the tray is turning"
        os.kill(tray._process.pid, signal.SIGKILL)
        killed = time.monotonic()
        if exit_done:
            tray._process.join()
        with pytest.raises(RealtimeFailed, match="died"):
            tray.apply(0.3, 0.0)
    time.sleep(0.3)
    trips = [e for e in ur.log() if e["event"] == "watchdog"]
    assert trips and trips[0]["silent_s"] < 0.25, "the controller stopped the robot within its watchdog's period"
    assert ur.state()["speed"] == [0.0] * 6 and time.monotonic() - killed < 5


def lab_spec(tmp_path, ur, motive):
    """The real-time process's spec for the twin: what a session builds from ``session_config``."""
    from coplay.clock.timing import LabTiming
    from coplay.hardware.calibration import Calibration
    from coplay.hardware.realtime import LabSpec

    config = session_config(tmp_path, ur, motive)
    mocap = {key: value for key, value in config.mocap.items() if key != "max_age"}
    return LabSpec(Calibration.load(config.calibration), MazeConfig(max_frames=MAX_FRAMES), ur.host,
                   robot_options={"acceleration": 20.0}, mocap_options=mocap, tray_options={"human_seats": ["tilt_y"]},
                   timing=LabTiming(watchdog_hz=5.0, command_gap=0.2, max_age=config.mocap["max_age"]))  # fmt: skip


@pytest.mark.timeout(120)
def test_a_real_time_process_asked_to_close_stops_the_robot_and_ends_by_itself(tmp_path, twin):
    """Not killed: it closes the robot (about 1.5 s of ur_rtde's disconnects) and the mocap within ``close_wait``.
    It was SIGKILLed after 11 s at every session's end while ``close_wait`` was 1 s, its mocap never shut down."""
    from coplay.hardware.realtime import RealtimeTray

    ur, motive = twin
    tray = RealtimeTray(lab_spec(tmp_path, ur, motive)).start()
    tray.reset(np.array([*MazeConfig().starts[0], 0, 0, 0, 0, 0, 0]))
    process, before = tray._process, len(ur.commands())
    tray.close()
    assert process.exitcode == 0, f"the real-time process was ended from outside (exit code {process.exitcode})"
    assert ur.commands()[before:] == ["speedStop", "stopScript"], "it stopped the robot on its way out"
