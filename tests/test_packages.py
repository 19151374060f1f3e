"""What each package says it holds: every name in its ``__all__`` is there, and the lazy ones stay lazy."""

import importlib
import json
import subprocess
import sys

import pytest

# Importing the package must not load these: each member that needs one imports it on first use.
LAZY = {
    "coplay.hardware": {"natnet", "rtde_control", "rtde_receive", "torch", "pandas", "matplotlib"},
    "coplay.lab": {"natnet", "rtde_control", "rtde_receive", "torch", "pandas", "matplotlib"},
    "coplay.analysis": {"torch", "pandas", "matplotlib", "trainers"},
    "partners": {"torch", "torchrl", "natnet", "trainers"},
    "coplay.web": {"starlette", "uvicorn", "websockets", "cryptography", "segno", "torch", "pyarrow"},
    # The web server loads no learner until a session asks for one (a fixed partner needs no torch).
    "coplay.web.server": {"torch", "trainers", "uvicorn", "cryptography", "pandas", "matplotlib"},
}


def loaded_by(statement: str) -> set[str]:
    """The top-level packages a fresh interpreter has loaded after ``statement``."""
    code = f"{statement}\nimport json, sys\nprint(json.dumps(sorted({{m.split('.')[0] for m in sys.modules}})))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    return set(json.loads(out.stdout.splitlines()[-1]))


@pytest.mark.parametrize("package", sorted(LAZY))
def test_importing_a_package_loads_none_of_its_members_heavy_dependencies(package):
    assert loaded_by(f"import {package}").isdisjoint(LAZY[package]), sorted(loaded_by(f"import {package}"))


@pytest.mark.parametrize("package", ["coplay.hardware", "coplay.lab", "coplay.analysis", "partners", "trainers"])
def test_every_name_a_package_exports_is_there_and_documented(package):
    module = importlib.import_module(package)
    assert module.__doc__ and len(module.__doc__.splitlines()) > 2, "its docstring says what it holds"
    missing = [name for name in module.__all__ if getattr(module, name, None) is None]
    assert not missing, missing
    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        module.no_such_name  # noqa: B018
