"""Learning works, not just runs: the pilot's first two phases make an agent that plays with the expert.

The full acceptance (the whole pilot, 3 seeds, two partners, a 100-trial final
test) is ``benchmarks/learning.py``; this is its first 1,000 frames and 40,000
offline updates (about 100 s with the compiled update) on one seed.
"""

import pytest
import torch

from coplay.env import MazeEnv
from partners import make_partner
from trainers.config import SACConfig
from trainers.curves import curve_points
from trainers.protocol import load_protocol, parse_protocol
from trainers.runner import ProtocolRun
from trainers.sac import SACTrainer


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_two_pilot_phases_next_to_the_expert_beat_the_untrained_agent():
    pilot = load_protocol("pilot")
    steps = [{"kind": "test", "trials": 10}]  # the untrained agent, on the same test seeds as every later test
    for _ in range(2):
        for step in pilot.steps:
            steps.append({k: v for k, v in vars(step).items() if v not in (0, False, None)})
    protocol = parse_protocol({"name": "pilot-first-two-phases", "steps": steps})
    assert [s.kind for s in protocol.schedule()] == ["test", "train", "offline", "test", "train", "offline", "test"]

    torch.manual_seed(0)
    env = MazeEnv()
    agent = SACTrainer(SACConfig(reward_scale=0.1, compile=True), seat="tilt_x", maze=env.config)
    partner = make_partner("scripted:expert", env.config, seat="tilt_y")
    history = ProtocolRun(protocol, {"tilt_x": agent, "tilt_y": partner}, env=env, seed=0, progress=False).run()

    untrained, *_, trained = curve_points(history)
    assert agent.frames_seen >= 1000 and agent.learner.updates >= 40_000
    assert trained["success_rate"] >= 0.5, trained
    assert trained["mean_score"] >= untrained["mean_score"] + 50, (untrained, trained)
