"""PacedTray: MujocoTray's game, step for step, in real time, its states streamed as the frames pass."""

import time

import numpy as np
import pytest

from coplay.core.config import MazeConfig
from coplay.env import MazeEnv
from coplay.physics.mujoco_tray import MujocoTray
from coplay.physics.paced_tray import PacedTray, Stopped
from coplay.play import run_trials
from coplay.play.recording import Recorder, load
from partners import make_partner

pytestmark = pytest.mark.timeout(120)


def test_tracing_states_inside_a_frame_leaves_the_physics_bit_for_bit_the_same():
    rng = np.random.default_rng(3)
    plain, traced = MujocoTray(), MujocoTray()
    traced.trace_every = 2
    for _ in range(120):
        command = tuple(float(c) for c in rng.uniform(-1, 1, 2))
        a, b = plain.apply(*command), traced.apply(*command)
        assert list(a.state) == list(b.state) and a.in_goal == b.in_goal and a.applied == b.applied
        assert [t for t, _ in traced.trace] == pytest.approx([0.02 * k for k in range(1, len(traced.trace) + 1)])
        if a.in_goal:
            break
        assert len(traced.trace) == 10 and traced.trace[-1][1] == list(b.state)


def test_a_paced_trial_is_the_simulated_trial_and_keeps_real_time(tmp_path):
    config = MazeConfig(max_frames=8)
    published = []
    tray = PacedTray(config, publish=lambda t, s, frame: published.append((time.time(), t, s, frame)))
    players = {seat: make_partner("scripted:expert", config, seat=seat) for seat in ("tilt_x", "tilt_y")}
    paced = run_trials(MazeEnv(backend=tray), players, 1, seed=5, recorder=Recorder(tmp_path / "r", config=config,
                                                                                     partners=players))  # fmt: skip
    simulated = run_trials(MazeEnv(config), players, 1, seed=5)
    assert paced == simulated
    states = [p for p in published if p[3] > 0]
    assert len(states) == 8 * 10  # 50 a second
    stamps = np.array([p[1] for p in states]).reshape(8, 10)
    # 20 ms apart within a frame; frames on the clock's deadlines (a late frame would restart it later, not sooner)
    assert np.diff(stamps, axis=1) == pytest.approx(np.full((8, 9), 0.02), abs=1e-6)
    assert np.all(np.diff(stamps[:, 0]) >= 0.2 - 1e-4)  # two clocks read one after the other: 0.1 ms of slack
    lead = [sent - stamp for sent, stamp, _, _ in states]
    assert min(lead) > -1e-3  # never shown before its time
    trial = load(tmp_path / "r").trials[0]
    timing = trial.frame_timing()
    assert [row["frame"] for row in timing] == list(range(8))
    assert all(0 <= row["late_ms"] < 50 and row["latency_ms"] >= 0 for row in timing)


def test_a_link_down_ends_the_trial_as_disconnected_without_moving_the_tray(tmp_path):
    config = MazeConfig(max_frames=50)
    down = {"now": False}
    tray = PacedTray(config, fault=lambda: "disconnected" if down["now"] else None)
    env = MazeEnv(backend=tray)
    env.reset(seed=0)
    step = {"tilt_x": np.array([1.0], dtype=np.float32), "tilt_y": np.array([1.0], dtype=np.float32)}
    env.step(step)
    before = tray.state().copy()
    down["now"] = True
    _, _, terminated, truncated, infos = env.step(step)
    assert truncated["tilt_x"] and not terminated["tilt_x"]
    assert infos["tilt_x"]["fault"] and env.truncation_reason == "disconnected"
    assert infos["tilt_x"]["safety_events"][0]["kind"] == "disconnected"
    assert np.array_equal(tray.state(), before) and not env.agents


def test_a_stopping_server_cuts_the_trial_short_and_it_is_recorded_so(tmp_path):
    config = MazeConfig(max_frames=50)
    tray = PacedTray(config)
    players = {seat: make_partner("zero", config, seat=seat) for seat in ("tilt_x", "tilt_y")}

    def stop_after_three(env, trial):
        if env.tray.sim.data.time > 0.5:
            tray.stop.set()

    with pytest.raises(Stopped):
        run_trials(MazeEnv(backend=tray), players, 1, seed=0, on_step=stop_after_three,
                   recorder=Recorder(tmp_path / "r", config=config, partners=players))  # fmt: skip
    (trial,) = load(tmp_path / "r").trials
    assert not trial.complete and "Stopped" in trial.entry["error"] and trial.entry["frames"] == 3
