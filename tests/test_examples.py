"""The examples (examples/) in reduced form: each trains for a few hundred frames, saves its model, and the
saved model is evaluated by ``coplay evaluate examples/X.py:policy``, as examples/README.md says to.

The full runs (the examples' defaults) are too long for the tests; docs/examples.md gives what they measured.
"""

import importlib.util
import json
import random
from pathlib import Path

import numpy as np
import pytest
import torch

from coplay.benchmark.evaluate import load_agent
from coplay.cli import main
from coplay.core.config import MazeConfig
from tests.test_evaluate import cheap_members

ROOT = Path(__file__).resolve().parent.parent
SEAT, OTHER = "tilt_x", "tilt_y"


MEMBERS = cheap_members()
# name, frames of the reduced run, the variable its factory reads, the file it saves
EXAMPLES = [
    ("sb3_sac", 300, "COPLAY_SB3_SAC_MODEL", "tilt_x.zip"),
    ("sb3_ppo", 256, "COPLAY_SB3_PPO_MODEL", "tilt_x.zip"),
    ("torchrl_mappo", 400, "COPLAY_MAPPO_MODEL", "policy.pt"),
]


def load_example(name):
    spec = importlib.util.spec_from_file_location(f"example_{name}", ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(autouse=True)
def isolated(monkeypatch):
    """The examples seed every generator and set torch's threads: the rest of the test session keeps its own."""
    monkeypatch.chdir(ROOT)  # the specs below are the README's, relative to the repository
    states = random.getstate(), np.random.get_state(), torch.get_rng_state(), torch.get_num_threads()
    yield
    random.setstate(states[0])
    np.random.set_state(states[1])
    torch.set_rng_state(states[2])
    torch.set_num_threads(states[3])


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Each example's reduced run, once: its output folder."""
    runs = {}
    for name, frames, _, saved in EXAMPLES:
        out = tmp_path_factory.mktemp(name)
        load_example(name).main(["--frames", str(frames), "--out", str(out)])
        assert (out / saved).is_file(), f"{name} saved no {saved}"
        runs[name] = out
    return runs


@pytest.mark.parametrize("name, variable", [(name, variable) for name, _, variable, _ in EXAMPLES])
def test_an_example_trains_and_coplay_evaluate_scores_it(name, variable, trained, monkeypatch, tmp_path, capsys):
    monkeypatch.setenv(variable, str(trained[name]))
    spec = f"examples/{name}.py:policy"
    out = tmp_path / "evaluation"
    argv = ["evaluate", spec, "--seat", SEAT, "--trials", "2", "--members", *MEMBERS, "--out", str(out)]
    code = main([*argv, "--no-progress"])
    printed, err = capsys.readouterr()
    assert code == 0, err
    assert "overall" in printed
    record = json.loads((out / "evaluation.json").read_text())
    assert record["agent"]["spec"] == spec and record["seat"] == SEAT
    assert str(trained[name]) in record["agent"]["describe"]["path"], "the model the variable names was played"
    assert sorted(p["name"] for p in record["partners"]) == sorted(MEMBERS)
    for partner in record["partners"]:
        assert partner["n"] == 2 and len(partner["scores"]) == 2 and 0 <= partner["mean_score"] <= 200
    assert record["overall"]["n"] == 2 * len(MEMBERS)


@pytest.mark.parametrize("name, variable", [(name, variable) for name, _, variable, _ in EXAMPLES])
def test_a_missing_model_is_named(name, variable, monkeypatch, tmp_path, capsys):
    monkeypatch.setenv(variable, str(tmp_path / "nothing"))
    code = main(["evaluate", f"examples/{name}.py:policy", "--seat", SEAT, "--trials", "1",
                 "--members", MEMBERS[0], "--out", str(tmp_path / "e"), "--no-progress"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and str(tmp_path / "nothing") in err and variable in err, err
    assert not (tmp_path / "e" / "evaluation.json").exists()


def test_the_sb3_policy_acts_as_the_saved_model(trained, monkeypatch):
    from stable_baselines3 import SAC

    monkeypatch.setenv("COPLAY_SB3_SAC_MODEL", str(trained["sb3_sac"]))
    example = load_example("sb3_sac")
    agent = load_agent("examples/sb3_sac.py:policy", SEAT, MazeConfig())
    model = SAC.load(trained["sb3_sac"] / "tilt_x.zip", device="cpu")
    agent.reset(SEAT, seed=0)
    for observation in np.random.default_rng(0).uniform(-0.1, 0.1, (5, 8)).astype(np.float32):
        expected, _ = model.predict(observation / example.SCALES, deterministic=True)
        np.testing.assert_array_equal(agent.act(observation), np.clip(expected.reshape(1), -1, 1))
    with pytest.raises(ValueError, match="tilt_y"):  # there is no tilt_y.zip in the run
        load_agent("examples/sb3_sac.py:policy", OTHER, MazeConfig())


def test_each_mappo_seat_plays_its_own_row_of_the_torchrl_policy(trained, monkeypatch):
    """The factory's seat is TorchRL's deterministic action for that seat's row of the trained MultiAgentMLP."""
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    monkeypatch.setenv("COPLAY_MAPPO_MODEL", str(trained["torchrl_mappo"]))
    example = load_example("torchrl_mappo")
    saved = torch.load(trained["torchrl_mappo"] / "policy.pt", weights_only=True)
    network = example.policy_network(saved["hidden"])
    network.load_state_dict(saved["policy"])
    actor = example.make_actor(example.make_env(), network)
    agents = {seat: load_agent("examples/torchrl_mappo.py:policy", seat, MazeConfig()) for seat in ("tilt_x", "tilt_y")}
    for observation in np.random.default_rng(1).uniform(-0.1, 0.1, (5, 8)).astype(np.float32):
        td = TensorDict({("agents", "observation"): torch.from_numpy(observation).expand(2, 8)}, [])
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            action = actor(td)["agents", "action"]
        for row, (seat, agent) in enumerate(agents.items()):
            agent.reset(seat)
            np.testing.assert_allclose(agent.act(observation), action[row].numpy(), rtol=0, atol=1e-6)
    assert not np.array_equal(agents["tilt_x"].act(observation), agents["tilt_y"].act(observation)), "two seats"


def test_the_critic_flag_shares_the_value_or_gives_each_seat_its_own(tmp_path):
    example = load_example("torchrl_mappo")
    torch.manual_seed(0)
    observations = torch.rand(5, 2, 8) * 0.1  # two seats that see different states: the critics must tell
    moved = observations.clone()
    moved[:, 1] += 0.05  # tilt_y's observation only
    critics = {flag: example.critic_network(shared=flag) for flag in (True, False)}
    shared, independent = (critics[flag](observations) for flag in (True, False))
    assert shared.shape == independent.shape == (5, 2, 1)
    torch.testing.assert_close(shared[:, 0], shared[:, 1], rtol=0, atol=0)  # one value for both seats
    assert not torch.allclose(critics[True](moved)[:, 0], shared[:, 0]), "the shared critic sees both seats"
    assert not torch.allclose(independent[:, 0], independent[:, 1])
    torch.testing.assert_close(critics[False](moved)[:, 0], independent[:, 0])  # tilt_x's sees tilt_x's alone
    path = example.main(["--frames", "200", "--critic", "independent", "--out", str(tmp_path)])
    saved = torch.load(path, weights_only=True)
    assert saved["critic"] == "independent" and saved["frames"] == 200
