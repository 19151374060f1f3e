"""The package's layers at run time: what importing the bottom of the stack pulls in."""

import json
import subprocess
import sys

import pytest

HEAVY = ("torch", "torchrl", "tensordict", "pyarrow", "pandas", "matplotlib", "partners", "trainers")


def loaded_by(statement: str) -> set[str]:
    """The top-level packages a fresh interpreter has loaded after ``statement``."""
    code = f"{statement}\nimport json, sys\nprint(json.dumps(sorted({{m.split('.')[0] for m in sys.modules}})))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    return set(json.loads(out.stdout.splitlines()[-1]))


@pytest.mark.parametrize(
    "statement",
    [
        "import coplay",
        "import coplay; coplay.parallel_env().reset(seed=0)",
        "from coplay.play import run_trials, Transition",
        "import coplay.partner",
    ],
)
def test_the_game_and_the_play_loop_load_no_partner_trainer_torch_or_pyarrow(statement):
    assert loaded_by(statement).isdisjoint(HEAVY), sorted(loaded_by(statement) & set(HEAVY))


def test_a_learned_partner_loads_torch_but_not_the_trainers():
    loaded = loaded_by("import partners.learned")
    assert "torch" in loaded and "trainers" not in loaded
