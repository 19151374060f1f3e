"""The compiled update (SACConfig.compile) computes what the eager update computes, for every learner."""

import copy

import pytest
import torch

from tests.test_trainers import random_batch
from trainers.config import SACConfig
from trainers.learner import SACLearner


def eager_twin(learner):
    """An eager learner in exactly the state of ``learner``."""
    twin = SACLearner(learner.config.replace(compile=False))
    twin.load_state_dict(copy.deepcopy(learner.state_dict()))
    return twin


def assert_same_run(compiled, eager, n):
    rng = torch.get_rng_state()
    got = compiled.update(n)
    torch.set_rng_state(rng)
    want = eager.update(n)
    assert got.keys() == want.keys()
    for key in want:
        assert got[key] == pytest.approx(want[key], rel=1e-4, abs=1e-5), key
    for key, value in eager.loss.state_dict().items():
        torch.testing.assert_close(compiled.loss.state_dict()[key], value, rtol=1e-4, atol=1e-5)
    assert compiled.updates == eager.updates


@pytest.mark.slow
def test_compiled_updates_match_eager_ones_for_two_learners_sharing_the_graph():
    torch.manual_seed(0)
    first = SACLearner(SACConfig(compile=True))
    first.add(random_batch(400, seed=1))
    assert_same_run(first, eager_twin(first), 3)
    # A second learner of the same config reuses the compiled graph: it must use its own weights and data.
    second = SACLearner(SACConfig(compile=True))
    second.add(random_batch(300, seed=2))
    second_eager = eager_twin(second)
    assert_same_run(second, second_eager, 3)
    assert not torch.equal(
        first.loss.state_dict()["qvalue_network_params.module.0.weight"],
        second.loss.state_dict()["qvalue_network_params.module.0.weight"],
    )
    # And it keeps matching after a round trip through its state.
    restored = SACLearner(SACConfig(compile=True))
    restored.load_state_dict(copy.deepcopy(second.state_dict()))
    assert_same_run(restored, second_eager, 2)
