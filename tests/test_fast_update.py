"""The compiled update (SACConfig.compile) computes what the eager update computes, for every learner."""

import copy
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from tests.test_trainers import random_batch
from trainers import fast_update, torch_internals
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


@pytest.mark.slow
def test_a_compiled_learner_with_a_floor_under_alpha_holds_it_as_the_eager_one_does():
    # Alpha starts just above the floor and tuning pushes it down: the floor binds within the 30 updates.
    learner = SACLearner(SACConfig(version="v2", alpha_init=0.05, alpha_min=0.045, lr=0.01, compile=True), seed=3)
    learner.add(random_batch(300, seed=4))
    eager = eager_twin(learner)
    assert_same_run(learner, eager, 30)
    # Adam leaves log alpha below the floor after an update; the next update uses the floor (float32).
    assert learner.loss.log_alpha.exp().item() < 0.0449
    assert learner.update(1)["alpha"] == pytest.approx(0.045, rel=1e-6)


# -- the version check: the compiled update only on the torch and TorchRL it was tested with ------
def test_only_the_tested_releases_count_as_tested():
    tested = torch_internals.TESTED
    assert torch_internals.untested({"torch": tested["torch"] + "+cpu", "torchrl": tested["torchrl"]}) == {}
    assert torch_internals.untested({"torch": tested["torch"] + "+cu126"}) == {}
    for version in ("9.9.9", tested["torch"] + "rc1", tested["torch"] + ".post1", "2.13"):
        assert torch_internals.untested({"torch": version}) == {"torch": version}
    assert torch_internals.untested({"torchrl": "0.15.0"}) == {"torchrl": "0.15.0"}


def test_compile_on_an_untested_torch_warns_once_and_runs_the_eager_update(monkeypatch):
    found = {**torch_internals.FOUND, "torch": "9.9.9"}
    monkeypatch.setattr(torch_internals, "FOUND", found)
    monkeypatch.setattr(torch_internals, "UNTESTED", torch_internals.untested(found))
    monkeypatch.setattr(torch_internals, "_warned", False)

    def never(*args, **kwargs):
        raise AssertionError("the compiled update was built on an untested torch")

    monkeypatch.setattr(torch, "compile", never)
    monkeypatch.setattr(fast_update, "_compiled", never)

    def learner(compile, batch_seed=1):
        torch.manual_seed(0)
        made = SACLearner(SACConfig(compile=compile))
        made.add(random_batch(400, seed=batch_seed))
        return made

    with pytest.warns(RuntimeWarning, match=r"tested with torch 2\.13\.0.*found torch 9\.9\.9") as record:
        fallback = learner(compile=True)
        again = learner(compile=True, batch_seed=2)  # a second learner, and a second ask: no second warning
        assert not torch_internals.compiled_update_supported()
    assert len([w for w in record if issubclass(w.category, RuntimeWarning)]) == 1
    assert fallback.config.compile and not fallback.compiled and not again.compiled
    eager = learner(compile=False)
    rng = torch.get_rng_state()
    got = fallback.update(3)
    torch.set_rng_state(rng)
    assert got == eager.update(3)
    for key, value in eager.loss.state_dict().items():
        assert torch.equal(fallback.loss.state_dict()[key], value), key
    assert again.update(2).keys() == got.keys()


def test_importing_the_trainers_leaves_the_warning_filters_alone():
    # The third-party packages first: gymnasium, for one, adds a filter for its own deprecations, and
    # torchrl.data imports ray where it is installed (the [ray] extra), which adds several.
    code = (
        "import warnings, torch, torchrl, torchrl.data, torchrl.objectives, tensordict, gymnasium, pettingzoo, mujoco\n"
        "before = list(warnings.filters)\n"
        "import trainers.torch_internals, trainers.fast_update, trainers.learner\n"
        "assert warnings.filters == before, [f for f in warnings.filters if f not in before]\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parents[1])
