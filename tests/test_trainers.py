"""The SAC trainer: hyperparameters, the paper's SAC v1 wiring, the trainer as a partner, and protocols."""

import math
import tomllib

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from coplay.core.errors import ConfigError
from coplay.env import MazeEnv
from coplay.play import run_trials
from partners import make_partner
from trainers.config import SACConfig
from trainers.learner import SACLearner
from trainers.protocol import ProtocolError, load_protocol, names, parse_protocol
from trainers.sac import SACTrainer


def random_batch(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(n, 8, generator=g),
            "action": torch.rand(n, 1, generator=g) * 2 - 1,
            "next": {
                "observation": torch.randn(n, 8, generator=g),
                "reward": torch.randn(n, 1, generator=g),
                "terminated": torch.rand(n, 1, generator=g) < 0.1,
                "done": torch.rand(n, 1, generator=g) < 0.1,
            },
        },
        batch_size=[n],
    )


# -- hyperparameters ------------------------------------------------------------------------------
def test_the_defaults_are_the_authors_hyperparameters():
    c = SACConfig()
    assert (c.version, c.hidden, c.layers, c.lr, c.batch_size, c.gamma, c.polyak, c.target_entropy) == (
        "v1", 32, 2, 1e-3, 128, 0.99, 0.995, -1.0,
    )  # fmt: skip
    assert (c.log_std_min, c.log_std_max) == (-20.0, 2.0)


@pytest.mark.parametrize(
    "changes, words",
    [({"version": "v3"}, "version"), ({"batch_size": 0}, "batch_size"), ({"polyak": 1.0}, "polyak")],
)
def test_bad_hyperparameters_are_named(changes, words):
    with pytest.raises(ValueError, match=words):
        SACConfig(**changes)
    with pytest.raises(ValueError, match="unknown SAC hyperparameter"):
        SACConfig.from_dict({"learning_rate": 1e-3})


def test_networks_are_two_by_32_tanh():
    learner = SACLearner()
    for module in (learner.actor, learner.qvalue, learner.value):
        linear = [m for m in module.modules() if isinstance(m, torch.nn.Linear)]
        assert [m.out_features for m in linear[:-1]] == [32, 32]
        assert any(isinstance(m, torch.nn.Tanh) for m in module.modules())
    assert SACLearner(SACConfig(version="v2")).value is None


# -- the paper's SAC v1 -----------------------------------------------------------------------------
def test_v1_targets_q_from_current_q_and_v_from_polyak_target():
    torch.manual_seed(0)
    learner = SACLearner()
    loss = learner.loss
    learner.add(random_batch(256))
    v_params = loss.value_network_params.clone()
    v_target = loss.target_value_network_params.clone()
    learner.update(1)
    # The V target is Polyak-averaged: target' = 0.995 target + 0.005 V' after the step.
    new_v = loss.value_network_params
    expected = v_target.apply(lambda t, v: 0.995 * t + 0.005 * v, new_v)
    got = loss.target_value_network_params
    for key in expected.keys(True, True):
        torch.testing.assert_close(got[key], expected[key])
    assert any((new_v[k] != v_params[k]).any() for k in new_v.keys(True, True)), "V learned"
    # The V loss's Q are the current Q networks (no delayed copy of Q in v1).
    for key in loss.qvalue_network_params.keys(True, True):
        torch.testing.assert_close(loss.target_qvalue_network_params[key], loss.qvalue_network_params[key].detach())


def test_each_q_network_trains_on_the_whole_batch():
    torch.manual_seed(1)
    learner = SACLearner()
    batch = random_batch(128, seed=3)
    doubled = torch.cat([batch, batch])
    losses = learner.loss(doubled)
    with torch.no_grad():
        td = batch.select("observation", "action").clone()
        qs = learner.loss._vmap_qnetworkN0(td, learner.loss.qvalue_network_params)["state_action_value"].squeeze(-1)
        nxt = batch["next"].clone()
        with learner.loss.target_value_network_params.to_module(learner.value):
            v_next = learner.value(nxt)["state_value"].squeeze(-1)
        target = batch["next", "reward"].squeeze(-1) + 0.99 * (~batch["next", "terminated"].squeeze(-1)) * v_next
        manual = ((qs - target) ** 2).mean()  # both Q networks over all 128 rows
    torch.testing.assert_close(losses["loss_qvalue"].detach(), manual, rtol=1e-4, atol=1e-6)


def test_state_dict_round_trip_continues_identically():
    torch.manual_seed(2)
    a = SACLearner(SACConfig(buffer_size=100))
    a.add(random_batch(150))  # the ring buffer has wrapped
    a.update(3)
    b = SACLearner(SACConfig(buffer_size=100))
    b.load_state_dict(a.state_dict())
    rng = torch.get_rng_state()
    la = a.update(4)
    torch.set_rng_state(rng)
    lb = b.update(4)
    assert la == lb and a.updates == b.updates == 7


def test_a_checkpoint_holds_the_transitions_stored_not_the_buffers_capacity(tmp_path):
    # The unbounded buffer preallocates a million rows: a state that kept views of them wrote 74 MB a seat.
    from trainers.checkpoint import save_checkpoint

    trainer = SACTrainer(SACConfig(), seat="tilt_x")
    trainer.learner.add(random_batch(200))
    for value in trainer.learner.state_dict()["buffer"]["next"].values():
        assert value.untyped_storage().nbytes() == value.numel() * value.element_size()
    path = save_checkpoint(tmp_path / "agent.pt", trainer)
    assert path.stat().st_size < 500_000
    again = SACLearner(SACConfig())
    again.load_state_dict(torch.load(path, weights_only=False)["trainer"]["learner"])
    assert len(again) == 200


# -- the trainer as a partner -----------------------------------------------------------------------
@pytest.fixture
def env():
    e = MazeEnv()
    yield e
    e.close()


def test_policy_is_frozen_within_a_trial_and_learns_between(env):
    torch.manual_seed(0)
    trainer = SACTrainer(seat="tilt_x")
    trainer.updates_per_frame, trainer.updates_per_trial = 1, 5
    partner = make_partner("scripted:expert", env.config, seat="tilt_y")
    seen = []

    def watch(env, trial):
        seen.append({k: v.clone() for k, v in trainer.learner.actor.state_dict().items()})

    (result,) = run_trials(env, {"tilt_x": trainer, "tilt_y": partner}, 1, seed=0, on_step=watch)
    during = seen[:-1]  # after the reset and every frame but the last, whose observe ends the trial
    assert all(all(torch.equal(s[k], during[0][k]) for k in s) for s in during), "no change within a trial"
    assert not all(torch.equal(seen[-1][k], during[0][k]) for k in seen[-1]), "learned when it ended"
    assert len(trainer.learner) == result.frames == trainer.frames_seen
    assert trainer.learner.updates == result.frames + 5


def test_tests_use_the_mean_and_store_nothing(env):
    torch.manual_seed(0)
    trainer = SACTrainer(seat="tilt_x")
    obs, _ = env.reset(seed=0)
    sampled = {float(trainer.act(obs["tilt_x"])[0]) for _ in range(5)}
    trainer.training = False
    means = {float(trainer.act(obs["tilt_x"])[0]) for _ in range(5)}
    assert len(sampled) == 5 and len(means) == 1
    run_trials(env, {"tilt_x": trainer, "tilt_y": make_partner("zero")}, 1, seed=0)
    assert len(trainer.learner) == 0 and trainer.learner.updates == 0


def test_observations_and_rewards_are_scaled_as_stored(env):
    trainer = SACTrainer(SACConfig(reward_scale=0.1), seat="tilt_x")
    run_trials(env, {"tilt_x": trainer, "tilt_y": make_partner("random")}, 1, seed=4)
    rows = trainer.learner.buffer[: len(trainer.learner)]
    assert rows["observation"].abs().max() <= 1.5, "positions, speeds, angles and rates all near [-1, 1]"
    rewards = rows["next", "reward"].flatten()
    assert torch.all(torch.isclose(rewards, torch.tensor(-0.1)) | torch.isclose(rewards, torch.tensor(1.0)))
    assert rows["next", "done"][-1] and rows["next", "done"].sum() == 1
    np.testing.assert_allclose(trainer.scales, [0.25, 0.25, 1.0, 1.0, 0.1, 0.1, 1.0, 1.0])


def test_bad_observations_and_seats_are_refused():
    trainer = SACTrainer(seat="tilt_y", name="agent")
    with pytest.raises(ValueError, match="agent.*not finite"):
        trainer.act(np.array([np.nan] + [0.0] * 7))
    with pytest.raises(ValueError, match=r"shape \(8,\)"):
        trainer.act(np.zeros(7))
    with pytest.raises(ValueError, match="tilt_y seat; it cannot fill 'tilt_x'"):
        trainer.reset("tilt_x")


def test_buffer_resize_keeps_the_newest_transitions():
    trainer = SACTrainer(SACConfig(buffer_size=100))
    batch = random_batch(130)
    trainer.learner.add(batch)  # wrapped: rows 30..129 are held
    trainer.set_buffer_size(40)
    rows = trainer.learner.buffer[:40]
    held = {tuple(r.tolist()) for r in rows["observation"]}
    assert held == {tuple(r.tolist()) for r in batch["observation"][90:]}
    trainer.learner.add(random_batch(1, seed=9))
    assert len(trainer.learner) == 40


# -- protocols ------------------------------------------------------------------------------------
def test_the_benchmarks_first_phase_is_nine_random_trials_long_and_eval_v1s_agents_keep_the_three_they_had():
    # docs/training.md#why-runs-fail: three trials of random play missed the goal in 16 of 40 self-play runs.
    def phases(name: str) -> list[tuple[str, int]]:
        return [(s.kind, s.frames or s.updates or s.trials) for s in load_protocol(name).schedule()]

    later = [("train", 500), ("offline", 20000), ("test", 10)]
    assert phases("benchmark") == [("train", 1500), ("offline", 20000), ("test", 10), *later, *later]
    assert phases("eval-v1-agents") == later * 3
    for name in ("benchmark", "eval-v1-agents"):
        protocol = load_protocol(name)
        assert protocol.sac == {"reward_scale": 0.1} and protocol.buffer_size == 0
        assert all(s.updates_per_frame == 1 for s in protocol.schedule() if s.kind == "train")


def test_shipped_protocols_carry_the_specs_numbers():
    assert set(names()) >= {"pilot", "pilot-group", "pretrain", "co-learning", "expert-agent"}
    pilot = load_protocol("pilot").schedule()
    assert sum(s.frames for s in pilot if s.kind == "train") == 3500
    assert all(s.updates_per_frame == 1 for s in pilot if s.kind == "train")
    assert sum(s.updates for s in pilot if s.kind == "offline") == 140_000
    assert [s.trials for s in pilot if s.kind == "test"] == [10] * 7
    assert load_protocol("pilot").buffer_size == 0
    group = load_protocol("pilot-group").schedule()
    assert [(s.kind, s.trials or s.updates) for s in group] == [
        ("train", 8), ("offline", 30000), ("train", 7), ("offline", 30000), ("test", 10), ("test", 10),
    ]  # fmt: skip
    assert group[-1].agent == "scripted:expert"
    co = load_protocol("co-learning")
    assert co.start == "checkpoint" and co.buffer_size == 1000
    assert [(s.trials, s.updates_per_trial, s.rest) for s in co.schedule()] == [(10, 200, True)] * 8
    assert not any(s.kind == "offline" for s in co.schedule())
    pre = load_protocol("pretrain")
    assert pre.partner == "scripted:expert" and [s.trials or s.updates for s in pre.steps[:2]] == [8, 30000]
    expert = load_protocol("expert-agent").steps
    assert (expert[0].trials, expert[1].updates) == (160, 256_000)


@pytest.mark.parametrize(
    "text, words",
    [
        ('name="x"\n[[steps]]\nkind="train"\ntrials=2\nframes=3\n', "exactly one of trials or frames"),
        ('name="x"\n[[steps]]\nkind="jump"\n', "kind must be one of"),
        ('name="x"\n[[steps]]\nkind="offline"\nupdates=-5\n', "updates must be an integer >= 0"),
        ('name="x"\nbufer_size=3\n[[steps]]\nkind="test"\ntrials=1\n', "unknown key"),
        ('name="x"\n[[steps]]\nkind="test"\ntrials=1\nupdates=4\n', "does not take"),
        ('name="x"\n', "at least one"),
    ],
)
def test_bad_protocols_are_named(text, words):
    with pytest.raises(ProtocolError, match=words):
        parse_protocol(tomllib.loads(text), "mine.toml")


def test_a_copied_protocol_file_loads(tmp_path):
    from trainers.protocol import protocol_text

    text, source = protocol_text("pilot")
    path = tmp_path / "short.toml"
    path.write_text(text.replace("repeat = 7", "repeat = 2"))
    mine = load_protocol(path)
    assert mine.repeat == 2 and mine.source == str(path) and len(mine.schedule()) == 6
    with pytest.raises(ProtocolError, match="no protocol 'nope'"):
        load_protocol("nope")
    assert not math.isnan(mine.steps[0].frames)


def test_v2_has_no_value_network_and_polyak_targets_for_q():
    torch.manual_seed(0)
    learner = SACLearner(SACConfig(version="v2"))
    learner.add(random_batch(256))
    losses = learner.update(3)
    assert "loss_value" not in losses and math.isfinite(losses["loss_qvalue"])
    q, target = learner.loss.qvalue_network_params, learner.loss.target_qvalue_network_params
    assert any(not torch.equal(q[k], target[k]) for k in q.keys(True, True)), "v2 bootstraps from a delayed Q copy"


# -- the named learners -----------------------------------------------------------------------------------------
def test_the_paper_learner_is_the_defaults_and_the_robust_one_is_sac_v2():
    from trainers.config import named_config

    assert named_config("paper") == SACConfig()
    robust = named_config("robust", {"reward_scale": 0.1}, {"compile": True})
    assert robust.learner == "robust" and (robust.version, robust.hidden) == ("v2", 64)
    assert robust.reward_scale == 0.1 and robust.compile
    assert named_config("paper", {"version": "v2"}).version == "v2", "a protocol's [sac] goes over the learner"


@pytest.mark.parametrize(
    "call, words",
    [
        (lambda c: c.named_config("fast"), "unknown learner 'fast'"),
        (lambda c: c.named_config("paper", {"learner": "robust"}), "name the learner with --learner"),
        (lambda c: c.SACConfig(learner="robust-ish"), "SACConfig.learner must be one of"),
    ],
)
def test_unknown_learners_are_refused_by_name(call, words):
    from trainers import config

    with pytest.raises(ConfigError, match=words):
        call(config)


def test_a_protocol_names_its_learner_and_a_wrong_name_is_refused():
    text = 'name="x"\nlearner="robust"\n[sac]\nreward_scale=0.1\n[[steps]]\nkind="test"\ntrials=1\n'
    assert parse_protocol(tomllib.loads(text), "mine.toml").learner == "robust"
    assert parse_protocol(tomllib.loads('name="x"\n[[steps]]\nkind="test"\ntrials=1\n')).learner == "paper"
    with pytest.raises(ProtocolError, match="learner must be one of"):
        parse_protocol(tomllib.loads(text.replace('"robust"', '"sturdy"')), "mine.toml")
    with pytest.raises(ProtocolError, match=r"mine.toml \[sac\]: name the learner"):
        parse_protocol(tomllib.loads(text.replace("reward_scale=0.1", 'learner="paper"')), "mine.toml")


def test_critic_norm_puts_a_layer_norm_in_each_critic_layer_and_leaves_the_actor_alone():
    from torch import nn

    learner = SACLearner(SACConfig(critic_norm=True), seed=0)
    for critic in (learner.qvalue, learner.value):
        assert sum(isinstance(m, nn.LayerNorm) for m in critic.modules()) == 2
    assert not any(isinstance(m, nn.LayerNorm) for m in learner.actor.modules())
