import json
from pathlib import Path

import numpy as np
import pytest
import torch

import coplay

torch.set_num_threads(1)  # tiny networks: more threads only contend on these 2-core machines


# -- how pytest-xdist shares the suite between its workers ---------------------------------------------
# Each test file is one unit of work (``--dist loadfile``: a module's fixtures run once), except the tests of COMPILED:
# they are one unit, so one worker runs them and the SAC update compiled for a configuration serves every later
# learner of that configuration instead of being compiled again (15 to 45 s each). The units are handed out longest
# first, by the seconds each took in a measured run (tests/unit_seconds.json), so that the last to finish is short.
# (xdist's own ``loadgroup`` cannot group them: it renames items in a way pytest 9 ignores.)
COMPILED = (
    "tests/test_compiled_reference.py::",
    "tests/test_fast_update.py::",
    "tests/test_learning.py::",
    "tests/test_population.py::test_a_compiled_population_member_is_the_compiled_learner_alone",
    "tests/test_training_runs.py::test_resume_gives_the_uninterrupted_run[compiled]",
)
UNIT_SECONDS = Path(__file__).with_name("unit_seconds.json")
UNKNOWN_SECONDS = 5.0  # a unit the table does not list yet: handed out among the short ones


def unit(nodeid: str) -> str:
    """The unit of work a test belongs to: ``compiled`` or its file's name."""
    if nodeid.startswith(COMPILED):
        return "compiled"
    return Path(nodeid.split("::", 1)[0]).name


def unit_seconds() -> dict[str, float]:
    return json.loads(UNIT_SECONDS.read_text()) if UNIT_SECONDS.exists() else {}


def pytest_addoption(parser):
    parser.addoption(
        "--write-unit-seconds",
        action="store_true",
        help=f"after a run on workers, write how long each unit of work took into tests/{UNIT_SECONDS.name}",
    )


def pytest_collection_modifyitems(config, items):
    """The units longest first (stable: within a unit, the order as written); each worker collects this order."""
    seconds = unit_seconds()
    items.sort(key=lambda item: -seconds.get(unit(item.nodeid), UNKNOWN_SECONDS))


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_make_scheduler(config, log):
    """``--dist loadfile`` with the units above, handed out in collection order."""
    from xdist.scheduler import LoadFileScheduling

    class UnitScheduling(LoadFileScheduling):
        def _split_scope(self, nodeid: str) -> str:
            return unit(nodeid)

    if config.getvalue("dist") != "loadfile":
        return None
    config.option.loadscopereorder = False  # xdist would put the units with the most tests first
    return UnitScheduling(config, log)


class UnitClock:
    """Sums each unit's test durations as the reports come in from the workers, and writes them at the end."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    def pytest_runtest_logreport(self, report):
        name = unit(report.nodeid)
        self.seconds[name] = self.seconds.get(name, 0.0) + report.duration

    def pytest_sessionfinish(self, session):
        measured = unit_seconds() | {name: round(s, 1) for name, s in self.seconds.items()}  # a part run: its units
        ordered = sorted(measured.items(), key=lambda kv: -kv[1])
        UNIT_SECONDS.write_text(json.dumps(dict(ordered), indent=1) + "\n")


def pytest_configure(config):
    if config.getoption("--write-unit-seconds") and not hasattr(config, "workerinput"):
        config.pluginmanager.register(UnitClock(), "coplay-unit-clock")


@pytest.fixture
def env():
    e = coplay.parallel_env()
    yield e
    e.close()


def play_actions(env, actions_by_frame, **reset_kwargs):
    """Reset, then step through a list of (theta_action, phi_action); return the stacked observations."""
    obs, _ = env.reset(**reset_kwargs)
    out = [obs["tilt_x"]]
    for ax, ay in actions_by_frame:
        if not env.agents:
            break
        obs, *_ = env.step({"tilt_x": np.array([ax], np.float32), "tilt_y": np.array([ay], np.float32)})
        out.append(obs["tilt_x"])
    return np.stack(out)


def rest_state(x, y, theta=0.0, phi=0.0, xd=0.0, yd=0.0):
    return [x, y, xd, yd, theta, phi, 0.0, 0.0]
