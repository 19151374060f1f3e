"""Population play: K learned agents in one batched forward (LearnedPopulation), the test-drive of many agents in
one pass, and cross-play with the trials of all pairings as the worlds of one vector env."""

import numpy as np
import pytest
import torch

from coplay.analysis.crossplay import crossplay, crossplay_vector
from coplay.analysis.testdrive import drive, drive_all, grid_states
from coplay.env import MazeEnv
from coplay.play import run_trials
from partners import make_partner
from partners.learned import LearnedPartner
from partners.learned_population import LearnedPopulation
from trainers.checkpoint import save_checkpoint
from trainers.config import SACConfig
from trainers.sac import SACTrainer


def expert_pairs(trials=6):
    """(observation, action) of the scripted expert in tilt_x beside another expert: what the clones learn."""
    seen = []

    class Watched:
        name = "watched"

        def __init__(self):
            self.inner = make_partner("scripted:expert", seat="tilt_x")

        def reset(self, seat, *, seed=None):
            self.inner.reset(seat, seed=seed)

        def act(self, observation):
            action = self.inner.act(observation)
            seen.append((observation.copy(), np.asarray(action, dtype=np.float32).copy()))
            return action

    run_trials(
        MazeEnv(), {"tilt_x": Watched(), "tilt_y": make_partner("scripted:expert", seat="tilt_y")}, trials, seed=1
    )
    return torch.as_tensor(np.stack([o for o, _ in seen])), torch.as_tensor(np.stack([a for _, a in seen]))


def clone(path, seed, pairs, steps=250):
    """An agent file whose actor imitates the expert (a few seconds of regression): it plays, often to the goal."""
    torch.manual_seed(seed)
    trainer = SACTrainer(seat="tilt_x")
    head = trainer.learner.actor.module[0].module
    x, y = pairs[0] / torch.as_tensor(trainer.scales), pairs[1].clamp(-0.97, 0.97)
    optimiser = torch.optim.Adam(head.parameters(), lr=3e-3)
    for _ in range(steps):
        loss = ((torch.tanh(head(x)[0]) - y) ** 2).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    return save_checkpoint(path, trainer, full=False)


@pytest.fixture(scope="module")
def agents(tmp_path_factory):
    """Two clones of the expert, one untrained agent, one of another shape and one for the other seat."""
    folder = tmp_path_factory.mktemp("population")
    pairs = expert_pairs()
    torch.manual_seed(7)
    files = {
        "clone0": clone(folder / "clone0.pt", 0, pairs),
        "clone1": clone(folder / "clone1.pt", 1, pairs),
        "fresh": save_checkpoint(folder / "fresh.pt", SACTrainer(seat="tilt_x"), full=False),
        "narrow": save_checkpoint(folder / "narrow.pt", SACTrainer(SACConfig(hidden=16), seat="tilt_x"), full=False),
        "other_seat": save_checkpoint(folder / "y.pt", SACTrainer(seat="tilt_y"), full=False),
    }
    return {name: str(path) for name, path in files.items()}


def some_states(n=3000, seed=0):
    rng = np.random.default_rng(seed)
    states = grid_states()
    return states[rng.integers(0, len(states), n)] * rng.uniform(0.5, 1.5, (n, 8)).astype(np.float32)


def test_a_population_acts_as_each_of_its_agents(agents):
    members = [LearnedPartner(agents["clone0"]), agents["clone1"], agents["fresh"]]  # partners or files
    population = LearnedPopulation(members)
    alone = [LearnedPartner(agents[n]) for n in ("clone0", "clone1", "fresh")]
    assert len(population) == 3 and population.seat == "tilt_x"
    assert population.names == [a.name for a in alone]
    states = some_states()
    shared = population.actions(states)
    assert shared.shape == (3, len(states)) and shared.dtype == np.float32
    own = np.stack([some_states(500, seed=k) for k in range(3)])
    mine = population.actions(own)
    which = np.random.default_rng(1).integers(0, 3, 400)
    rows = population.actions_of(states[:400], which)
    population._layers = None  # the general path (functional_call under vmap), for the test-drive's actions
    general = population.actions(states)
    for k, agent in enumerate(alone):
        expected = agent.actions(states)[:, 0]
        np.testing.assert_allclose(shared[k], expected, rtol=0, atol=1e-6)
        np.testing.assert_allclose(general[k], expected, rtol=0, atol=1e-6)
        np.testing.assert_allclose(mine[k], agent.actions(own[k])[:, 0], rtol=0, atol=1e-6)
        np.testing.assert_allclose(rows[which == k], expected[:400][which == k], rtol=0, atol=1e-6)
        assert float(agent.act(states[7])[0]) == pytest.approx(float(shared[k, 7]), abs=1e-6)
    assert np.abs(shared[0] - shared[2]).max() > 0.1, "the agents are not one agent three times"


def test_a_population_refuses_what_it_cannot_stack(agents):
    with pytest.raises(ValueError, match="differ in shape.*narrow.pt': '2 x 16'"):
        LearnedPopulation([agents["clone0"], agents["narrow"]])
    with pytest.raises(ValueError, match="different seats.*'tilt_y'"):
        LearnedPopulation([agents["clone0"], agents["other_seat"]])
    with pytest.raises(ValueError, match="at least one agent"):
        LearnedPopulation([])
    with pytest.raises(TypeError, match="a sequence of agent files"):
        LearnedPopulation(agents["clone0"])
    population = LearnedPopulation([agents["clone0"], agents["fresh"]])
    for bad in (np.zeros((5, 7)), np.zeros((3, 5, 8)), np.zeros(8)):
        with pytest.raises(ValueError, match=r"observations must be \[M, 8\].*\[2, M, 8\]"):
            population.actions(bad)
    with pytest.raises(ValueError, match=r"indices must be in \[0, 2\)"):
        population.actions_of(np.zeros((2, 8)), [0, 2])
    with pytest.raises(ValueError, match="W agent indices"):
        population.actions_of(np.zeros((2, 8)), [0])


def test_drive_all_gives_every_agent_its_own_drive(agents):
    names = ("clone0", "clone1", "fresh", "narrow", "other_seat")  # three stack; two drive alone
    partners = {n: LearnedPartner(agents[n]) for n in names}
    states = grid_states()[::7]
    together = drive_all(partners, states)
    assert list(together) == list(names)
    for name, agent in partners.items():
        np.testing.assert_allclose(together[name], drive(agent, states), rtol=0, atol=1e-6)


def maker(spec):
    return lambda seat: make_partner(spec, seat=seat)


def test_the_play_path_is_the_same_in_any_batch(agents):
    """act, play_actions and actions_of (float64 inside) give each row the same float32 action in batches of
    any size; the test-drive's float32 actions differ from batch to batch in the last bit (why play is not)."""
    names = ("clone0", "clone1", "fresh")
    alone = [LearnedPartner(agents[n]) for n in names]
    population = LearnedPopulation(alone)
    states = some_states(1500, seed=3)
    single = np.stack([[agent.act(o)[0] for o in states] for agent in alone])  # [K, n], one row at a time
    assert single.dtype == np.float32
    which = np.random.default_rng(2).integers(0, len(alone), len(states))
    for size in (1, 7, 64, 256, 1000):
        parts = range(0, len(states), size)
        for k, agent in enumerate(alone):
            got = np.concatenate([agent.play_actions(states[i : i + size])[:, 0] for i in parts])
            assert np.array_equal(got, single[k]), f"{names[k]} in batches of {size}"
        rows = np.concatenate([population.actions_of(states[i : i + size], which[i : i + size]) for i in parts])
        assert np.array_equal(rows, single[which, np.arange(len(states))]), f"actions_of in batches of {size}"
    assert np.array_equal(population.play_actions(states), single)
    population._layers64 = None  # the general path: functional_call under vmap
    assert np.array_equal(population.play_actions(states), single)
    drive32 = alone[0].actions(states)[:, 0]
    one_by_one = np.array([alone[0].actions(o[None])[0, 0] for o in states])
    assert not np.array_equal(drive32, one_by_one), "float32 rounds otherwise in a batch: the reason for float64"
    np.testing.assert_allclose(drive32, single[0], rtol=0, atol=1e-6)


def test_crossplay_in_worlds_plays_the_sequential_trials(agents):
    players = {"clone0": f"learned:{agents['clone0']}", "clone1": f"learned:{agents['clone1']}"}
    players["expert"] = "scripted:expert"
    agent_makers = {name: maker(spec) for name, spec in players.items()}
    # Three partners (one with an own agent, one learned) and two trials a block: ten blocks, more than most of the
    # world counts below, so worlds take block after block; any size would do for "the same trials, to the bit".
    partner_makers = {p: maker(f"scripted:{p}") for p in ("S1", "S4")}
    partner_makers["learned_y"] = maker(f"learned:{agents['other_seat']}")  # a learned partner in the other seat
    play = {"trials": 2, "seed": 4, "own": {"S4": "clone1"}}
    sequential = crossplay(agent_makers, partner_makers, **play)
    blocks = []
    worlds = crossplay_vector(
        agent_makers, partner_makers, population=False, on_block=lambda b, s: blocks.append(b), **play
    )
    assert worlds == sequential, "each world plays its block's trials as run_trials does, to the bit"
    assert len(blocks) == len({(b.partner, b.agent, b.role) for b in blocks}) == len(sequential) // 2 == 10
    assert crossplay_vector(agent_makers, partner_makers, population=False, worlds=2, **play) == sequential
    learned = [r for r in sequential if r["agent"] != "expert"]
    assert 0 < sum(r["success"] for r in learned) < len(learned), "the clones play: some trials end in the goal"
    # One batched forward per frame for all learned players: the same trials, to the bit (they play in float64).
    for many in (256, 5, 2, 1):
        assert crossplay_vector(agent_makers, partner_makers, worlds=many, **play) == sequential, f"{many} worlds"
    with pytest.raises(ValueError, match="worlds must be a whole number"):
        crossplay_vector(agent_makers, partner_makers, worlds=0, **play)
