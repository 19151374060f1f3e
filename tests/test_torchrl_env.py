"""The maze as a TorchRL env: PettingZooWrapper with a group per seat, partners as TensorDict modules."""

import torch
from tensordict.nn import TensorDictSequential
from torchrl.envs.utils import check_env_specs

from coplay.env import MazeEnv
from coplay.play import run_trials
from partners import make_partner
from trainers.sac import SACTrainer
from trainers.torchrl_env import PartnerModule, torchrl_env


def test_specs_have_a_group_per_seat():
    env = torchrl_env()
    check_env_specs(env)
    td = env.reset()
    assert td["tilt_x", "observation"].shape == (1, 8) and td["tilt_y", "observation"].shape == (1, 8)
    assert env.full_action_spec["tilt_x", "action"].shape == (1, 1)


def test_a_rollout_is_the_trial_coplay_play_gives():
    def pair():
        return make_partner("scripted:S2", seat="tilt_x"), make_partner("scripted:intermediate", seat="tilt_y")

    x, y = pair()
    policy = TensorDictSequential(PartnerModule(x, "tilt_x", seed=5), PartnerModule(y, "tilt_y", seed=5))
    env = torchrl_env()
    start = env.reset(seed=5)  # as run_trials' seeded first trial: corner 0 (the wrapper's own reset took a turn)
    rollout = env.rollout(200, policy, auto_reset=False, tensordict=start, break_when_any_done=True)
    (played,) = run_trials(MazeEnv(), dict(zip(("tilt_x", "tilt_y"), pair(), strict=True)), 1, seed=5)
    assert len(rollout) == played.frames
    assert int(rollout["next", "tilt_x", "info", "score"][-1]) == played.score
    assert bool(rollout["next", "tilt_y", "done"][-1]) and not rollout["next", "tilt_y", "done"][:-1].any()


def test_a_learner_collects_and_learns_through_torchrl():
    torch.manual_seed(0)
    learner = SACTrainer(seat="tilt_x")
    learner.updates_per_frame = 1
    expert = PartnerModule(make_partner("scripted:expert", seat="tilt_y"), "tilt_y", seed=0)
    env = torchrl_env()
    policy = TensorDictSequential(PartnerModule(learner, "tilt_x"), expert)
    frames = 0
    for _ in range(2):
        rollout = env.rollout(200, policy, break_when_any_done=True)
        assert bool(rollout["is_init"][0]) and not rollout["is_init"][1:].any(), "one trial per rollout"
        learner.add_rollout(rollout)
        frames += len(rollout)
    assert len(learner.learner) == learner.learner.updates == learner.frames_seen == frames
    assert learner.trials_seen == 2 and expert.trials == 2
    stored = learner.learner.buffer[:frames]
    torch.testing.assert_close(stored["action"][-len(rollout) :], rollout["tilt_x", "action"].reshape(-1, 1))
