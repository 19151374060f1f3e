"""trainers.diagnostics: the probe reads a learner without changing its run, and the watch names collapse."""

import json

import pandas as pd
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from tests.test_population import protocol
from tests.test_trainers import random_batch
from trainers.config import SACConfig
from trainers.diagnostics import CollapseWatch, ReturnBounds, probe
from trainers.learner import SACLearner

PAPER = ReturnBounds.of(step_reward=-1.0, goal_reward=10.0, reward_scale=0.1, gamma=0.99)

# Two training trials of 10 updates each, then 75 offline updates: with offline chunks of 50 (OFFLINE_CHUNK, 1,000 in
# a real run; see small_chunks) the learner is probed after each trial and twice offline.
SHORT = """
name = "short"
[sac]
reward_scale = 0.1
[[steps]]
kind = "train"
trials = 2
updates_per_trial = 10
[[steps]]
kind = "offline"
updates = 75
[[steps]]
kind = "test"
trials = 2
"""


@pytest.fixture
def small_chunks(monkeypatch):
    """Offline steps run (and are probed) in chunks of 50 updates, not 1,000: the same probes on fewer updates."""
    monkeypatch.setattr("trainers.runner.OFFLINE_CHUNK", 50)


def test_the_paper_tasks_returns_at_a_reward_scale_of_a_tenth_lie_in_minus_ten_to_one():
    assert (PAPER.low, PAPER.high) == pytest.approx((-10.0, 1.0))


@given(
    st.integers(0, 2000),
    st.booleans(),
    st.floats(0.5, 0.999),
    st.floats(0.01, 10.0),
)
def test_every_discounted_return_of_the_task_lies_within_its_bounds(frames, reached, gamma, scale):
    step, goal = -1.0 * scale, 10.0 * scale
    ret = sum(step * gamma**t for t in range(frames)) + (gamma**frames * goal if reached else 0.0)
    # A trial cut short is bootstrapped: its value goes on as if it never ended, the low end.
    bounds = ReturnBounds.of(step_reward=-1.0, goal_reward=10.0, reward_scale=scale, gamma=gamma)
    assert bounds.low - 1e-9 <= ret <= bounds.high + 1e-9


def filled_learner(version="v1"):
    learner = SACLearner(SACConfig(version=version, reward_scale=0.1), seed=5)
    batch = random_batch(300, seed=2)
    batch["next", "reward"] = torch.where(batch["next", "terminated"], 1.0, -0.1)
    learner.add(batch)
    return learner


@pytest.mark.parametrize("version", ["v1", "v2"])
def test_a_probe_draws_nothing_from_the_learner_or_torch(version):
    learner = filled_learner(version)
    learner.update(20)
    global_state, own_state = torch.get_rng_state(), learner.generator.get_state()
    weights = {k: v.clone() for k, v in learner.loss.state_dict().items()}
    first = probe(learner, PAPER)
    assert probe(learner, PAPER) == first, "the same weights, the same numbers"
    assert torch.equal(torch.get_rng_state(), global_state) and torch.equal(learner.generator.get_state(), own_state)
    for key, value in learner.loss.state_dict().items():
        assert torch.equal(value, weights[key]), key
    assert first["buffer_size"] == 300 and first["updates_per_transition"] == pytest.approx(20 / 300)
    assert 0.0 <= first["saturation"] <= 1.0 and first["alpha"] > 0


def test_a_critic_that_claims_more_than_the_task_can_give_is_out_of_bounds():
    learner = filled_learner()
    numbers = probe(learner, PAPER)
    assert numbers["out_of_bounds"] == 0.0 and numbers["excess"] == 0.0  # fresh networks: values near 0
    with torch.no_grad():
        # With alpha 1 (fresh) soft values may reach 1 + log 2 / (1 - gamma) = 70; with alpha 0.01, 1.7.
        learner.loss.log_alpha.fill_(torch.tensor(0.01).log())
        last = [k for k in learner.loss.qvalue_network_params.keys(True, True)][-1]  # the output layer's bias
        learner.loss.qvalue_network_params.get(last).fill_(40.0)
    numbers = probe(learner, PAPER)
    assert numbers["return_high"] == pytest.approx(1 + 0.01 * 0.6931 * 100, abs=1e-3)
    assert numbers["q_min"] > 35 and numbers["out_of_bounds"] > 0.3
    assert numbers["excess"] > 3.0
    said = CollapseWatch().on_probe(numbers, updates=7)
    assert len(said) == 1 and "diverging" in said[0] and "7 updates" in said[0]


def test_an_actor_pinned_to_the_end_of_its_range_is_saturated():
    learner = filled_learner()
    assert probe(learner, PAPER)["saturation"] < 0.5
    with torch.no_grad():
        bias = [k for k in learner.loss.actor_network_params.keys(True, True)][-1]
        learner.loss.actor_network_params.get(bias)[0] = 8.0  # loc: tanh(8) = 0.99999
    numbers = probe(learner, PAPER)
    assert numbers["saturation"] == 1.0 and numbers["mean_action_abs"] > 0.99
    watch = CollapseWatch()
    assert "saturated" in watch.on_probe(numbers, updates=3)[0]
    assert watch.on_probe(numbers, updates=4) == [], "said once"


def test_a_test_that_falls_after_a_pass_is_a_collapse_and_an_early_failure_is_not():
    watch = CollapseWatch()
    assert watch.on_test(0.2, 100) == [] and watch.on_test(0.9, 200) == [] and watch.on_test(0.6, 300) == []
    said = watch.on_test(0.3, 400)
    assert len(said) == 1 and "90%" in said[0] and "30%" in said[0]
    restored = CollapseWatch()
    restored.load(watch.state())
    assert restored.warnings == watch.warnings and restored.on_test(0.0, 500) == []


@pytest.mark.slow
def test_a_probed_run_is_the_run_unprobed_and_writes_what_it_saw(tmp_path, small_chunks):
    from trainers.launch import new_run

    setup = {"partner": "scripted:intermediate", "compile": False, "progress": False, "seed": 4}
    probed = new_run(protocol(SHORT), tmp_path / "probed", log=True, **setup)
    plain = new_run(protocol(SHORT), tmp_path / "plain", diagnose=False, **setup)
    history = probed.run()
    assert history == plain.run()
    assert (tmp_path / "probed" / "trials.csv").read_bytes() == (tmp_path / "plain" / "trials.csv").read_bytes()
    rows = pd.read_csv(tmp_path / "probed" / "learner.csv")
    # One row per training trial and per offline chunk of 50 updates.
    assert list(rows["kind"]) == ["train", "train", "offline", "offline"]
    assert list(rows["updates"]) == [10, 20, 20 + 50, 20 + 75]
    assert rows["frames"].iloc[-1] == sum(row["frames"] for row in history if row["kind"] == "train")
    assert (tmp_path / "probed" / "learner.png").stat().st_size > 10_000
    assert not (tmp_path / "plain" / "learner.csv").exists()
    scalars = tmp_path / "probed" / "logs" / "csv" / "scalars"
    logged = {path.stem for path in scalars.rglob("*.csv")}
    assert {"q_mean", "td_error", "alpha", "entropy", "saturation", "grad_norm_q"} <= logged
    assert "warnings" in json.loads((tmp_path / "probed" / "run.json").read_text())


def test_runs_in_lockstep_are_probed_without_changing_what_they_learn(small_chunks):
    from trainers.launch import new_population
    from trainers.runner import run_lockstep

    setup = {"partner": "scripted:intermediate", "compile": False, "progress": False}
    probed = new_population(protocol(SHORT), [None, None], seed=8, **setup)
    plain = new_population(protocol(SHORT), [None, None], seed=8, diagnose=False, **setup)
    assert run_lockstep(probed) == run_lockstep(plain)
    assert all(len(run.diagnostics) == 4 for run in probed) and not any(run.diagnostics for run in plain)


def test_alpha_that_swings_through_an_offline_phase_is_an_oscillation_and_a_steady_one_is_not():
    steady, swinging = CollapseWatch(), CollapseWatch()
    for i in range(20):
        assert steady.on_probe({"alpha": 0.010 + 0.001 * (i % 2)}, updates=1000 * i, phase=1) == []
        said = swinging.on_probe({"alpha": 0.004 if i % 4 < 2 else 0.02}, updates=1000 * i, phase=1)
        assert (said != []) == (i == 14), i  # judged from the 15th probe: 5 after the first 10
    assert "alpha swings" in swinging.warnings[0]["text"]
    other_phases = CollapseWatch()
    for i in range(20):  # the same swing, spread over phases of 4 probes: never 5 late ones in one phase
        assert other_phases.on_probe({"alpha": 0.004 if i % 4 < 2 else 0.02}, updates=i, phase=i // 4) == []


def test_a_buffer_without_a_frame_at_the_goal_is_said_to_have_nothing_to_learn_from():
    watch = CollapseWatch()
    assert watch.on_probe({"buffer_size": 999.0, "buffer_goal_share": 0.0}, updates=1) == []
    assert watch.on_probe({"buffer_size": 1200.0, "buffer_goal_share": 0.001}, updates=2) == []
    said = watch.on_probe({"buffer_size": 1200.0, "buffer_goal_share": 0.0}, updates=3)
    assert len(said) == 1 and "none of the 1200 frames stored reached the goal" in said[0]


def test_without_discount_a_trial_that_never_ends_is_unbounded_by_its_step_rewards_sign():
    assert ReturnBounds.of(step_reward=-1.0, goal_reward=10.0, reward_scale=0.1, gamma=1.0).low == float("-inf")
    assert ReturnBounds.of(step_reward=1.0, goal_reward=10.0, reward_scale=1.0, gamma=1.0).high == float("inf")
    assert ReturnBounds.of(step_reward=0.0, goal_reward=10.0, reward_scale=1.0, gamma=1.0).low == 0.0
