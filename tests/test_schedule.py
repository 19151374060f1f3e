"""How the suite is shared between pytest-xdist's workers (tests/conftest.py): units of work, longest first."""

import json
import subprocess
import sys
from pathlib import Path

from tests.conftest import COMPILED, UNIT_SECONDS, unit

ROOT = Path(__file__).parent.parent


def collected(request) -> list[str]:
    """The whole suite's node ids in collection order: this session's, or a fresh collection when only a part runs."""
    files = {path.name for path in Path(__file__).parent.glob("test_*.py")}
    mine = [item.nodeid for item in request.session.items]
    if {Path(nodeid.split("::")[0]).name for nodeid in mine} == files:
        return mine
    command = [sys.executable, "-m", "pytest", "--collect-only", "-q", "-n", "0", "-p", "no:cacheprovider"]
    out = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return [line for line in out.splitlines() if "::" in line]


def test_every_compiled_entry_names_collected_tests_and_they_form_one_unit(request):
    nodeids = collected(request)
    for prefix in COMPILED:  # a test renamed or moved would silently leave the unit and compile on its own again
        assert any(nodeid.startswith(prefix) for nodeid in nodeids), f"COMPILED names no collected test: {prefix}"
    assert unit("tests/test_training_runs.py::test_resume_gives_the_uninterrupted_run[compiled]") == "compiled"
    assert (
        unit("tests/test_training_runs.py::test_resume_gives_the_uninterrupted_run[eager]") == "test_training_runs.py"
    )


def test_the_seconds_table_lists_only_units_that_exist_and_the_suite_runs_longest_first(request):
    units = [unit(nodeid) for nodeid in collected(request)]
    seconds = json.loads(UNIT_SECONDS.read_text())
    assert set(seconds) <= set(units), f"{UNIT_SECONDS.name} lists units no longer collected"
    assert all(isinstance(s, float | int) and s >= 0 for s in seconds.values())
    order = list(dict.fromkeys(units))  # the units in the order they are handed out
    known = [seconds[name] for name in order if name in seconds]
    assert known == sorted(known, reverse=True), "the units are collected longest first"
