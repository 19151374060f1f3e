"""PopulationLearner: K SAC learners updated as one; each member is the SACLearner trained alone."""

import copy

import numpy as np
import pytest
import torch

from coplay.core.errors import ConfigError
from partners.learned import LearnedPartner
from tests.test_trainers import random_batch
from trainers.checkpoint import load_trainer, save_checkpoint
from trainers.config import SACConfig
from trainers.learner import SACLearner
from trainers.population import PopulationLearner
from trainers.sac import SACTrainer

SEEDS = (11, 12, 13, 14)
# Float rounding: the population's batched products sum in another order than TorchRL's (measured: < 1e-7
# after 25 updates).
TIGHT = {"rtol": 1e-5, "atol": 1e-6}


def data(member, part, n=None, seed_base=0):
    """Member ``member``'s ``part``-th batch of transitions: distinct for every member and part."""
    return random_batch(n or 150 + 40 * member + 10 * part, seed=1000 * seed_base + 10 * member + part)


def assert_same_learner(state, alone):
    """``state`` (a member_state_dict) is ``alone``'s state, to float rounding."""
    want = alone.state_dict()
    assert state["updates"] == want["updates"]
    assert state["loss"].keys() == want["loss"].keys()
    for key, value in want["loss"].items():
        torch.testing.assert_close(state["loss"][key], value, **TIGHT, msg=key)
    for i, moments in want["optimizer"]["state"].items():
        for name, value in moments.items():
            torch.testing.assert_close(state["optimizer"]["state"][i][name], value, **TIGHT, msg=f"{i} {name}")
    assert state["optimizer"]["param_groups"] == want["optimizer"]["param_groups"]
    assert torch.equal(state["generator"], want["generator"]), "the same random draws, in the same order"
    assert state["buffer_writer"] == want["buffer_writer"]
    torch.testing.assert_close(state["buffer"], want["buffer"], rtol=0, atol=0)


def assert_same_losses(got, want):
    assert got.keys() == want.keys()
    for key in want:
        assert got[key] == pytest.approx(want[key], rel=1e-5, abs=1e-6), key


@pytest.mark.parametrize(("version", "critic_norm"), [("v1", False), ("v2", False), ("v1", True), ("v2", True)])
def test_a_member_trained_in_a_population_is_the_learner_trained_alone(version, critic_norm):
    # A ring buffer of 300 rows that wraps for some members; members hold different numbers of transitions.
    config = SACConfig(version=version, buffer_size=300, critic_norm=critic_norm)
    population = PopulationLearner(config, SEEDS)
    alone = [SACLearner(config, seed=seed) for seed in SEEDS]  # what coplay train's learner is, seeded
    for m, learner in enumerate(alone):
        population.add(m, data(m, 0))
        learner.add(data(m, 0))
    got = population.update(10)
    for m, learner in enumerate(alone):
        assert_same_losses(got[m], learner.update(10))
        population.add(m, data(m, 1))  # the second part wraps the ring buffer of members 2 and 3
        learner.add(data(m, 1))
    got = population.update(15)
    for m, learner in enumerate(alone):
        assert_same_losses(got[m], learner.update(15))
        assert_same_learner(population.member_state_dict(m), learner)
    assert population.sizes == [len(learner) for learner in alone] == [300, 300, 300, 300]
    # Copies: torch.save writes a view's whole storage, here every member's rows.
    for value in population.member_state_dict(0)["buffer"]["next"].values():
        assert value.untyped_storage().nbytes() == value.numel() * value.element_size()


def test_the_alone_learner_is_the_one_coplay_train_builds():
    # coplay train (trainers.launch.new_run) seeds torch, builds its SACTrainer and gives its learner its own
    # generator: a population member of that seed starts in the same state, and draws the same numbers.
    from trainers.launch import new_run

    run = new_run(protocol(LEARN_ONCE), None, seed=5, compile=False, progress=False)
    learner = run.learners["tilt_x"].learner
    population = PopulationLearner(learner.config, seeds=[5])
    assert learner.generator is not None
    assert_same_learner(population.member_state_dict(0), learner)
    # A learner built without a seed draws from torch's global RNG, as it always did.
    assert SACLearner().generator is None and "generator" not in SACLearner().state_dict()


def test_members_do_not_depend_on_each_other_or_on_the_population_size():
    config = SACConfig()
    first = PopulationLearner(config, SEEDS)
    other = PopulationLearner(config, SEEDS)
    small = PopulationLearner(config, SEEDS[:2])
    for m in range(4):
        first.add(m, data(m, 0))
        # Member 2 gets other data, and more of it.
        other.add(m, data(m, 0, n=400, seed_base=7) if m == 2 else data(m, 0))
        if m < 2:
            small.add(m, data(m, 0))
    first.update(8)
    other.update([8, 8, 12, 8])
    small.update(8)
    for m in (0, 1, 3):
        a, b = first.member_state_dict(m), other.member_state_dict(m)
        for key in a["loss"]:
            assert torch.equal(a["loss"][key], b["loss"][key]), (m, key)
        assert torch.equal(a["generator"], b["generator"])
    for m in (0, 1):
        a, b = first.member_state_dict(m), small.member_state_dict(m)
        for key in a["loss"]:
            torch.testing.assert_close(a["loss"][key], b["loss"][key], **TIGHT)
    changed = first.member_state_dict(2)["loss"], other.member_state_dict(2)["loss"]
    assert not torch.equal(*(s["qvalue_network_params.module.0.weight"] for s in changed)), "member 2 did differ"


def test_uneven_update_counts_and_empty_buffers_leave_the_others_as_they_were():
    config = SACConfig(version="v2")
    population = PopulationLearner(config, SEEDS)
    alone = [SACLearner(config, seed=seed) for seed in SEEDS]
    for m in (0, 1, 3):  # member 2 holds nothing yet
        population.add(m, data(m, 0))
        alone[m].add(data(m, 0))
    before = population.member_state_dict(2)
    got = population.update([3, 0, 5, 1])
    assert got[1] == {} and got[2] == {}
    for m, n in enumerate([3, 0, 0, 1]):
        if n:
            assert_same_losses(got[m], alone[m].update(n))
    for m in (0, 1, 3):
        assert_same_learner(population.member_state_dict(m), alone[m])
    after = population.member_state_dict(2)
    assert after["updates"] == 0 and after["buffer"] == {}
    for key in before["loss"]:
        assert torch.equal(before["loss"][key], after["loss"][key])
    assert torch.equal(before["generator"], after["generator"])


@pytest.mark.parametrize("version", ["v1", "v2"])
def test_a_floor_under_alpha_holds_it_and_a_member_is_still_the_learner_alone(version):
    # Alpha starts just above the floor and the entropy is above its target, so tuning pushes alpha down within a
    # few updates: the floor binds for the members that update most, and member 1 (no updates) keeps its own.
    floored = SACConfig(version=version, alpha_init=0.05, alpha_min=0.045, lr=0.01)
    population = PopulationLearner(floored, SEEDS)
    alone = [SACLearner(floored, seed=seed) for seed in SEEDS]
    free = SACLearner(floored.replace(alpha_min=0.0), seed=SEEDS[3])
    for m, learner in enumerate(alone):
        population.add(m, data(m, 0))
        learner.add(data(m, 0))
    free.add(data(3, 0))
    counts = [3, 0, 12, 30]
    got = population.update(counts)
    for m, (learner, n) in enumerate(zip(alone, counts, strict=True)):
        if n:
            assert_same_losses(got[m], learner.update(n))
        assert_same_learner(population.member_state_dict(m), learner)
    free.update(30)
    # The reported alpha is the one the update used: never below the floor, and at it once tuning has pushed.
    assert got[3]["alpha"] == pytest.approx(0.045, rel=1e-6)
    assert all(got[m]["alpha"] >= 0.045 * (1 - 1e-6) for m in (0, 2, 3))
    assert free.loss.log_alpha.exp().item() < 0.04, "without the floor the same updates take alpha below it"


def test_an_alpha_floor_outside_its_range_is_refused():
    for bad in (-0.1, 1.0, 2.0, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match="alpha_min"):
            SACConfig(alpha_min=bad)


def test_from_learners_continues_each_learner_and_shares_its_generator():
    config = SACConfig()
    learners = [SACLearner(config, seed=seed) for seed in SEEDS[:3]]
    twins = [SACLearner(config, seed=seed) for seed in SEEDS[:3]]
    for m, (learner, twin) in enumerate(zip(learners, twins, strict=True)):
        for x in (learner, twin):
            x.add(data(m, 0))
            x.update(2 + m)  # each has its own Adam step count
    population = PopulationLearner.from_learners(learners)
    assert population.generators[1] is learners[1].generator
    obs = torch.randn(3, 8, generator=torch.Generator().manual_seed(0))
    # A learner acting between updates draws from the stream its member then updates from.
    sampled = [learner.act(obs[m], deterministic=False) for m, learner in enumerate(learners)]
    for m, twin in enumerate(twins):
        torch.testing.assert_close(twin.act(obs[m], deterministic=False), sampled[m], rtol=0, atol=0)
    population.update(4)
    for m, twin in enumerate(twins):
        twin.update(4)
        assert_same_learner(population.member_state_dict(m), twin)
        population.write_member(m, learners[m])
        assert_same_learner(learners[m].state_dict(), twin)
        assert learners[m].generator is population.generators[m]


def test_a_member_written_as_a_checkpoint_is_a_partner_that_acts_like_the_member(tmp_path):
    config = SACConfig()
    population = PopulationLearner(config, SEEDS[:2])
    for m in range(2):
        population.add(m, data(m, 0))
    population.update(5)
    trainer = SACTrainer(config, seat="tilt_y")
    trainer.learner = population.member(1)
    path = save_checkpoint(tmp_path / "agent-tilt_y.pt", trainer)
    partner = LearnedPartner(path)
    raw = np.array([[0.1, -0.2, 0.3, 0.0, 0.05, -0.02, 0.4, 0.0], [0.0, 0.1, -0.5, 0.2, 0.0, 0.03, 0.0, 0.1]])
    mean = population.act(torch.from_numpy(raw / trainer.scales).float().expand(2, 2, 8), deterministic=True)
    np.testing.assert_allclose(partner.actions(raw), mean[1].numpy(), rtol=1e-6, atol=1e-7)
    restored, _ = load_trainer(path)
    assert_same_learner(population.member_state_dict(1), restored.learner)
    # It goes on learning alone exactly as it would have in the population.
    restored.learner.update(3)
    population.update(3)
    assert_same_learner(population.member_state_dict(1), restored.learner)


def test_bad_populations_are_refused():
    with pytest.raises(ValueError, match="at least one member"):
        PopulationLearner(SACConfig(), k=0)
    with pytest.raises(ValueError, match="at least one member"):
        PopulationLearner(SACConfig(), seeds=[])
    with pytest.raises(ValueError, match="at least one member"):
        PopulationLearner.from_learners([])
    with pytest.raises(ValueError, match="size"):
        PopulationLearner(SACConfig())
    with pytest.raises(ValueError, match="k=3 but 2 seeds"):
        PopulationLearner(SACConfig(), seeds=[1, 2], k=3)
    with pytest.raises(ConfigError, match=r"member 1 differs from member 0 in \{'lr': \(0.001, 0.01\)\}"):
        PopulationLearner([SACConfig(), SACConfig(lr=1e-2)])
    with pytest.raises(ConfigError, match="hidden"):
        PopulationLearner.from_learners([SACLearner(), SACLearner(SACConfig(hidden=16))])
    population = PopulationLearner(SACConfig(), k=2)
    with pytest.raises(ValueError, match="one count >= 0, or 2 of them"):
        population.update([1, 2, 3])
    with pytest.raises(ValueError, match="one count >= 0"):
        population.update(-1)
    with pytest.raises(IndexError, match="member 2 is not in a population of 2"):
        population.add(2, data(0, 0))
    with pytest.raises(ValueError, match="lack"):
        population.add(0, data(0, 0).exclude(("next", "terminated")))
    assert population.update(3) == [{}, {}], "nothing stored: nothing to learn from"


# -- the learner's own generator ----------------------------------------------------------------------
def test_a_learner_draws_from_its_own_generator_only():
    a, b = SACLearner(seed=3), SACLearner(seed=3)
    for x in (a, b):
        x.add(data(0, 0))
    torch.manual_seed(1)
    got = a.update(3)
    torch.manual_seed(2)  # another global RNG state: the same updates
    assert b.update(3) == got
    state = torch.get_rng_state()
    a.act(torch.zeros(8), deterministic=False)
    a.update(1)
    assert torch.equal(torch.get_rng_state(), state), "the global RNG is left as it was"
    # A checkpoint from before the generator was saved still loads (it keeps the new learner's generator).
    old = copy.deepcopy(a.state_dict())
    del old["generator"]
    c = SACLearner()
    c.load_state_dict(old)
    assert c.updates == a.updates


@pytest.mark.slow
def test_a_compiled_population_member_is_the_compiled_learner_alone():
    config = SACConfig(compile=True)
    population = PopulationLearner(config, SEEDS[:2])
    alone = [SACLearner(config, seed=seed) for seed in SEEDS[:2]]
    assert population.compiled and alone[0].compiled
    for m, learner in enumerate(alone):
        population.add(m, data(m, 0))
        learner.add(data(m, 0))
    got = population.update(20)
    for m, learner in enumerate(alone):
        # The compiled learner itself matches the eager one to rel 1e-4 (tests/test_fast_update.py).
        want = learner.update(20)
        for key in want:
            assert got[m][key] == pytest.approx(want[key], rel=1e-4, abs=1e-5), key
        for key, value in learner.state_dict()["loss"].items():
            torch.testing.assert_close(population.member_state_dict(m)["loss"][key], value, rtol=1e-4, atol=1e-5)


# -- coplay train --population ------------------------------------------------------------------------
SHORT = """
name = "short"
[[steps]]
kind = "train"
frames = 60
updates_per_frame = 1
[[steps]]
kind = "offline"
updates = 40
[[steps]]
kind = "test"
trials = 1
"""


# Acting only with the initial actor (one training trial, then offline updates): nothing in the run amplifies the
# float rounding by which a member differs from the learner alone. (Updates per frame in lockstep: SHORT.)
LEARN_ONCE = """
name = "learn-once"
[[steps]]
kind = "train"
trials = 1
updates_per_trial = 20
[[steps]]
kind = "offline"
updates = 40
"""


def protocol(text):
    import tomllib

    from trainers.protocol import parse_protocol

    return parse_protocol(tomllib.loads(text), "mine.toml", text)


def test_runs_in_lockstep_learn_what_they_learn_alone():
    from trainers.launch import new_population, new_run
    from trainers.runner import run_lockstep

    setup = {"partner": "scripted:intermediate", "compile": False, "progress": False}
    runs = new_population(protocol(LEARN_ONCE), [None, None], seed=3, **setup)
    histories = run_lockstep(runs)
    for k, run in enumerate(runs):
        alone = new_run(protocol(LEARN_ONCE), None, seed=3 + k, **setup)
        assert histories[k] == alone.run()
        member, learner = run.learners["tilt_x"], alone.learners["tilt_x"]
        assert (
            not member.deferred and member.pending_updates == 0 and member.last_losses.keys() == {*learner.last_losses}
        )
        assert_same_learner(member.learner.state_dict(), learner.learner)


def test_coplay_train_population_writes_each_run_as_its_own_folder(tmp_path, capsys):
    from coplay.cli import main
    from trainers.launch import new_run
    from trainers.runner import run_lockstep

    proto = tmp_path / "short.toml"
    proto.write_text(SHORT)
    common = ["train", "--protocol", str(proto), "--eager", "--no-progress", "--partner", "scripted:intermediate"]
    assert main([*common, "--population", "2", "--seed", "3", "--out", str(tmp_path / "pop")]) == 0
    printed = capsys.readouterr().out
    assert "-- seed 3" in printed and "-- seed 4" in printed
    for seed in (3, 4):
        folder = tmp_path / "pop" / f"s{seed}"
        assert {"run.pt", "run.json", "trials.csv", "agent-tilt_x.pt"} <= {p.name for p in folder.iterdir()}
        LearnedPartner(folder / "agent-tilt_x.pt")  # what coplay play --tilt-x learned:FILE reads
        trainer, _ = load_trainer(folder / "agent-tilt_x.pt")
        assert trainer.learner.updates > 100 and len(trainer.learner) == trainer.frames_seen > 60
    # Seed 3 beside seed 10 instead of 4: the same run, to the bit (a member depends on no other member).
    setup = {"partner": "scripted:intermediate", "compile": False, "progress": False}
    runs = [new_run(protocol(SHORT), tmp_path / f"beside{seed}", seed=seed, **setup) for seed in (3, 10)]
    run_lockstep(runs)
    assert (tmp_path / "beside3" / "trials.csv").read_text() == (tmp_path / "pop" / "s3" / "trials.csv").read_text()
    got = load_trainer(tmp_path / "beside3" / "agent-tilt_x.pt")[0].learner.state_dict()
    want = load_trainer(tmp_path / "pop" / "s3" / "agent-tilt_x.pt")[0].learner.state_dict()
    for key, value in want["loss"].items():
        assert torch.equal(got["loss"][key], value), key
    assert main([*common, "--population", "2", "--resume", str(tmp_path / "pop" / "s3")]) != 0
    assert "resumes on its own: coplay train --resume DIR" in capsys.readouterr().err


class _Breaks:
    """A partner that fails at its 30th frame: the run it plays in raises mid-trial."""

    name = "breaks"

    def __init__(self) -> None:
        self.frames = 0

    def reset(self, seat, *, seed=None):
        pass

    def act(self, observation):
        self.frames += 1
        if self.frames == 30:
            raise ValueError("the partner broke")
        return np.zeros(1, np.float32)


@pytest.mark.timeout(120)
def test_a_run_that_fails_in_lockstep_stops_the_others_with_its_own_error():
    from trainers.launch import new_population
    from trainers.runner import run_lockstep

    runs = new_population(protocol(SHORT), [None, None, None], seed=3, compile=False, progress=False)
    runs[1].seats["tilt_y"] = _Breaks()
    with pytest.raises(ValueError, match="the partner broke"):
        run_lockstep(runs)  # the other two stop at their next meeting: no hang
    assert all(not trainer.deferred and run.sync is None for run in runs for trainer in run.learners.values())


def test_runs_started_from_one_checkpoint_follow_their_own_seeds(tmp_path):
    from trainers.checkpoint import save_checkpoint
    from trainers.launch import new_run

    start = new_run(protocol(LEARN_ONCE), None, seed=1, compile=False, progress=False)
    start.run()
    path = save_checkpoint(tmp_path / "agent-tilt_x.pt", start.learners["tilt_x"])

    def stream(seed):
        run = new_run(protocol(LEARN_ONCE), None, seed=seed, start=path, compile=False, progress=False)
        return torch.randint(0, 2**30, (4,), generator=run.learners["tilt_x"].learner.generator).tolist()

    assert stream(5) == stream(5)
    assert stream(5) != stream(6), "two seeds from one checkpoint draw two streams"


@pytest.mark.parametrize("version", ["v1", "v2"])
def test_a_member_reset_in_a_population_is_the_learner_reset_alone(version):
    config = SACConfig(version=version, reset_offline=True)
    population = PopulationLearner(config, SEEDS[:2])
    alone = [SACLearner(config, seed=seed) for seed in SEEDS[:2]]
    for m, learner in enumerate(alone):
        population.add(m, data(m, 0))
        learner.add(data(m, 0))
    population.update(12)
    for learner in alone:
        learner.update(12)
    before = population.member_state_dict(1)
    population.reset(1)
    alone[1].reset()
    after = population.member_state_dict(1)
    assert not torch.equal(after["loss"]["log_alpha"], before["loss"]["log_alpha"]), "alpha back to its start"
    assert after["optimizer"]["state"] == {} and after["updates"] == before["updates"] == 12
    assert torch.equal(after["buffer"]["observation"], before["buffer"]["observation"]), "the buffer is kept"
    assert_same_learner(population.member_state_dict(0), alone[0])  # the other member is untouched
    got = population.update(8)
    for m, learner in enumerate(alone):
        assert_same_losses(got[m], learner.update(8))
        assert_same_learner(population.member_state_dict(m), learner)


def test_runs_that_reset_before_offline_steps_learn_in_lockstep_what_they_learn_alone():
    from trainers.launch import new_population, new_run
    from trainers.runner import run_lockstep

    setup = {"partner": "scripted:intermediate", "compile": False, "progress": False, "sac": {"reset_offline": True}}
    runs = new_population(protocol(LEARN_ONCE), [None, None], seed=3, **setup)
    histories = run_lockstep(runs)
    for k, run in enumerate(runs):
        alone = new_run(protocol(LEARN_ONCE), None, seed=3 + k, **setup)
        assert histories[k] == alone.run()
        member, learner = run.learners["tilt_x"].learner.state_dict(), alone.learners["tilt_x"].learner.state_dict()
        assert member["updates"] == learner["updates"] and torch.equal(member["generator"], learner["generator"])
        # Adam's first steps from the fresh start (m / sqrt(v) of gradients near 0) amplify the population's
        # rounding: measured at most 1e-5 after 40 offline updates.
        for key, value in learner["loss"].items():
            torch.testing.assert_close(member["loss"][key], value, rtol=1e-4, atol=1e-4, msg=key)
