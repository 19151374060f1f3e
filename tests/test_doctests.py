"""The public entry points' Examples sections run as they are written (doctest)."""

import doctest
import importlib

import pytest

# The modules whose docstrings show an entry point at work.
MODULES = [
    "coplay.core.config",  # coplay.preset
    "coplay.tasks.registry",  # coplay.make_env
    "coplay.env.maze",  # coplay.parallel_env
    "coplay.vector.maze",  # coplay.vector_env
    "coplay.play.single_seat",  # coplay.SingleSeatEnv
    "coplay.play.seat_vector",  # SeatVectorEnv
    "coplay.play.world_trials",  # run_world_trials
    "partners.registry",  # partners.make_partner
    "partners.gymnasium_envs",  # gymnasium.make("coplay/...")
    "trainers.runner",  # trainers.ProtocolRun
    "trainers.run_folder",  # trainers.run_folder.RunFolder
    "coplay.benchmark.evaluate",  # coplay evaluate
    "coplay.benchmark.suite",  # load_suite
    "coplay.benchmark.stats",  # iqm
    "coplay.live.summary",
]


@pytest.mark.parametrize("name", MODULES)
def test_the_examples_in_the_docstrings_run_as_written(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0, f"{name} shows no example"
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples in {name} failed (see above)"
