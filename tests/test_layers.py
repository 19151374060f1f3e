"""The package's layers at run time: what importing the bottom of the stack pulls in."""

import pytest

from tests.forked_imports import run_forked

HEAVY = ("torch", "torchrl", "tensordict", "pyarrow", "pandas", "matplotlib", "partners", "trainers")


STATEMENTS = [
    "import coplay",
    "import coplay; coplay.parallel_env().reset(seed=0)",
    "from coplay.play import run_trials, Transition",
    "import coplay.play.partner",
    "import partners.learned",
]
# Loaded once before the forks, none of them HEAVY or the project's (checked), so whatever HEAVY package a child
# holds after its statement, the statement loaded.
LIGHT = ("numpy", "mujoco", "gymnasium", "pettingzoo")
_loaded: dict[str, set[str]] = {}


def loaded_by(statement: str) -> set[str]:
    """The top-level packages a fresh interpreter has loaded after ``statement`` (one of ``STATEMENTS``)."""
    if not _loaded:
        for said, done in run_forked(STATEMENTS, preload=LIGHT, absent=(*HEAVY, "coplay")).items():
            assert done["error"] == "", f"{said!r} failed: {done['error']}"
            _loaded[said] = set(done["modules"])
    return _loaded[statement]


@pytest.mark.parametrize("statement", STATEMENTS[:4])
def test_the_game_and_the_play_loop_load_no_partner_trainer_torch_or_pyarrow(statement):
    assert loaded_by(statement).isdisjoint(HEAVY), sorted(loaded_by(statement) & set(HEAVY))


def test_a_learned_partner_loads_torch_but_not_the_trainers():
    loaded = loaded_by("import partners.learned")
    assert "torch" in loaded and "trainers" not in loaded


def test_every_module_sits_in_one_folder_of_the_layers_contract():
    """The contract names folders, one a line; a module outside all of them (one put back at the top of
    ``coplay/``, or a new folder left out of the contract) would escape the layers unseen."""
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    contracts = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
    layers = next(c for c in contracts if c["type"] == "layers")["layers"]
    assert all("|" not in line and ":" not in line for line in layers), "one folder a line"
    modules = [
        ".".join(path.relative_to(root).with_suffix("").parts)
        for package in ("coplay", "partners", "trainers")
        for path in (root / package).rglob("*.py")
    ]
    outside = [
        m.removesuffix(".__init__")
        for m in modules
        if m != "coplay.__init__" and sum(m == f or m.startswith(f + ".") for f in layers) != 1
    ]
    assert not outside, outside
