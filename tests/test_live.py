"""coplay.live: the live-session loop the lab and the browser share, on the plain simulated maze."""

import pytest

from coplay.core.config import MazeConfig
from coplay.core.errors import ConfigError, OutputExistsError
from coplay.env import MazeEnv
from coplay.live import PLAN_FILE, LivePlan, LiveSession
from coplay.play.recording import load
from partners import make_partner

pytestmark = pytest.mark.timeout(240)
PROTOCOL = """name = "live-test"
start = "untrained"
buffer_size = 1000

[[steps]]
kind = "train"
trials = 2
updates_per_trial = 5
"""


class Crash(Exception):
    pass


def crash_at(trial_number):
    def hook(trial):
        if trial == trial_number:
            raise Crash(f"stopped before trial {trial}")

    return hook


def session(tmp_path, plan, **hooks):
    config = MazeConfig(max_frames=5)
    person = make_partner("scripted:novice", config, seat="tilt_y")
    return LiveSession(plan, MazeEnv(config), {"tilt_y": person}, tmp_path / "s", **hooks)


def test_a_protocol_session_stopped_before_its_first_trial_ended_resumes(tmp_path):
    (tmp_path / "p.toml").write_text(PROTOCOL)
    plan = LivePlan(participant="P", humans={"tilt_y": "scripted:novice"}, protocol=str(tmp_path / "p.toml"))
    with pytest.raises(Crash):
        session(tmp_path, plan, on_trial_start=crash_at(0)).run()
    assert (tmp_path / "s" / PLAN_FILE).exists() and (tmp_path / "s" / "run.pt").exists()
    history = session(tmp_path, plan).run(resume=True)
    assert [row["trial"] for row in history] == [0, 1]
    assert [t.entry["run_trial"] for t in load(tmp_path / "s" / "recording").trials] == [0, 1]


def test_a_partner_session_resumed_plays_the_trials_it_had_not_finished(tmp_path):
    plan = LivePlan(participant="P", humans={"tilt_y": "scripted:novice"}, partner="zero", trials=3)
    with pytest.raises(Crash):
        session(tmp_path, plan, on_trial_start=crash_at(2)).run()
    with pytest.raises(OutputExistsError):
        session(tmp_path, plan).run()  # a fresh run does not write over it
    history = session(tmp_path, plan).run(resume=True)
    assert [row["trial"] for row in history] == [0, 1, 2]
    trials = load(tmp_path / "s" / "recording").trials
    assert [(t.entry["run_trial"], t.complete) for t in trials] == [(0, True), (1, True), (2, True)]


def test_a_bad_agent_or_partner_leaves_no_folder_that_looks_like_a_session(tmp_path):
    plan = LivePlan(participant="P", humans={"tilt_y": "scripted:novice"}, partner="scripted:nobody")
    with pytest.raises(ConfigError):
        session(tmp_path, plan).run()
    assert not (tmp_path / "s" / PLAN_FILE).exists()
    plan = LivePlan(participant="P", humans={"tilt_y": "scripted:novice"}, protocol="co-learning")
    with pytest.raises(ConfigError, match="starts from an agent"):
        session(tmp_path, plan).run()
    assert not (tmp_path / "s" / PLAN_FILE).exists()
    session(tmp_path, LivePlan(participant="P", humans={"tilt_y": "x"}, partner="zero", trials=1)).run()


@pytest.mark.parametrize(
    "changes, words",
    [
        ({"humans": {}}, "one or both seats"),
        ({"humans": {"tilt_z": "x"}}, "one or both seats"),
        ({"humans": {"tilt_x": "a", "tilt_y": "b"}, "partner": "zero"}, "both seats"),
        ({"partner": None}, "either a protocol"),
        ({"protocol": "pilot"}, "either a protocol"),
        ({"trials": 0}, "trials"),
    ],
)
def test_a_plan_that_cannot_be_played_is_refused(changes, words):
    fields = {"participant": "P", "humans": {"tilt_y": "x"}, "partner": "zero", **changes}
    with pytest.raises(ConfigError, match=words):
        LivePlan(**fields)


def test_a_protocol_session_runs_torch_on_one_thread_as_coplay_train_does(tmp_path):
    """With the other core busy, two threads made an eager update 3 to 5 times slower here; a person waits for them."""
    import torch

    (tmp_path / "p.toml").write_text(PROTOCOL)
    plan = LivePlan(participant="P", humans={"tilt_y": "scripted:novice"}, protocol=str(tmp_path / "p.toml"))
    torch.set_num_threads(2)  # torch's default here; the suite's conftest sets 1
    try:
        session(tmp_path, plan).run()
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(1)
