"""run_world_trials: blocks of trials as the worlds of one VectorMazeEnv, each block run_trials' trials to the bit."""

import numpy as np
import pytest

from coplay.env import SEATS, MazeEnv
from coplay.play import TrialBlock, run_trials, run_world_trials
from coplay.play.trials import trial_corner
from coplay.vector import VectorMazeEnv
from partners import make_partner

# (tilt_x, tilt_y, trials, seed): blocks of other lengths, so that worlds free up at other times and take the next.
PLAN = [
    ("scripted:expert", "scripted:S1", 4, 11),
    ("scripted:P2", "scripted:expert", 2, 12),
    ("scripted:S4", "scripted:S2", 0, 13),  # a block of no trials is done when it comes up
    ("scripted:expert", "scripted:expert", 5, 14),
    ("zero", "scripted:P1", 1, 15),
    ("scripted:S1", "scripted:P2", 3, 16),
]


def pair(x, y):
    return {"tilt_x": make_partner(x, seat="tilt_x"), "tilt_y": make_partner(y, seat="tilt_y")}


def blocks():
    return [TrialBlock(pair(x, y), trials, seed) for x, y, trials, seed in PLAN]


@pytest.fixture(scope="module")
def sequential():
    maze = MazeEnv()
    try:
        return [run_trials(maze, pair(x, y), trials, seed=seed) for x, y, trials, seed in PLAN]
    finally:
        maze.close()


@pytest.mark.parametrize("worlds", [2, 3, 8])
def test_the_worlds_play_the_sequential_trials_of_every_block(sequential, worlds):
    env = VectorMazeEnv(worlds, autoreset=False, threads=1)
    reported = []
    try:
        played = run_world_trials(env, blocks(), on_block=lambda b, results: reported.append((b, list(results))))
    finally:
        env.close()
    assert played == sequential, "each block plays run_trials' trials, whatever world plays it"
    assert sorted(reported) == list(enumerate(sequential)), "every block is reported once, with its results"
    n_starts = len(env.configs[0].starts)
    for done, (_, _, trials, _) in zip(played, PLAN, strict=True):
        assert [r.trial for r in done] == list(range(trials))
        assert [r.start_corner for r in done] == [trial_corner(r.trial, n_starts) for r in done]
    assert any(r.success for done in played for r in done) and not all(r.success for done in played for r in done)


class TiltYActor:
    """Acts for tilt_y of the even blocks, all worlds at once, through the partners' own act."""

    def __init__(self, the_blocks):
        self.blocks, self.calls = the_blocks, 0

    def acts_for(self, block, seat):
        return seat == "tilt_y" and block % 2 == 0

    def act(self, observations, blocks, actions):
        self.calls += 1
        for w, b in enumerate(blocks):
            if b >= 0 and self.acts_for(b, "tilt_y"):
                actions[w, SEATS.index("tilt_y")] = self.blocks[b].partners["tilt_y"].act(observations["tilt_y"][w])[0]


def test_an_actor_for_all_worlds_replaces_the_partners_it_acts_for(sequential):
    """Scripted partners keep state from frame to frame: a second act per frame, or none, would change the trials."""
    the_blocks = blocks()
    actor = TiltYActor(the_blocks)
    env = VectorMazeEnv(2, autoreset=False, threads=1)
    try:
        assert run_world_trials(env, the_blocks, actor=actor) == sequential
    finally:
        env.close()
    assert actor.calls > 0


class Fixed:
    """A partner that always gives one action."""

    name = "fixed"

    def __init__(self, action):
        self.action = action

    def reset(self, seat, *, seed=None):
        pass

    def act(self, observation):
        return self.action


class Learner(Fixed):
    def observe(self, transition):
        pass


def test_what_the_worlds_refuse():
    with pytest.raises(ValueError, match="autoreset=False"):
        run_world_trials(VectorMazeEnv(1), blocks())
    env = VectorMazeEnv(2, autoreset=False, threads=1)
    try:
        with pytest.raises(ValueError, match="block 0: trials must be a whole number >= 0"):
            run_world_trials(env, [TrialBlock(pair("zero", "zero"), -1)])
        with pytest.raises(ValueError, match="missing \\['tilt_y'\\]"):
            run_world_trials(env, [TrialBlock({"tilt_x": make_partner("zero", seat="tilt_x")}, 1)])
        learning = {"tilt_x": Learner(np.zeros(1, np.float32)), "tilt_y": make_partner("zero", seat="tilt_y")}
        with pytest.raises(ValueError, match="block 0: the partner for tilt_x learns"):
            run_world_trials(env, [TrialBlock(learning, 1)])
        assert run_world_trials(env, []) == []
    finally:
        env.close()


@pytest.mark.parametrize(
    ("action", "message"),
    [(np.zeros(2), r"must have shape \(1,\)"), ("left", "is not numeric"), (np.array([np.nan]), "must be finite")],
)
def test_a_bad_action_is_refused_as_maze_env_refuses_it(action, message):
    players = {"tilt_x": make_partner("zero", seat="tilt_x"), "tilt_y": Fixed(action)}
    maze = MazeEnv()
    with pytest.raises(ValueError, match=message) as sequential:
        run_trials(maze, players, 1, seed=0)
    maze.close()
    env = VectorMazeEnv(1, autoreset=False, threads=1)
    try:
        with pytest.raises(ValueError, match=message) as worlds:
            run_world_trials(env, [TrialBlock(players, 1, 0)])
    finally:
        env.close()
    assert str(worlds.value) == str(sequential.value)
