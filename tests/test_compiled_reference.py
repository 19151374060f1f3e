"""The compiled update's runs against stored numbers, on the processor they were measured on.

The small study's reference (tests/test_study.py) runs eager. The compiled update is what long runs use
(``coplay train``, ``coplay study --config paper``), and inductor's kernels round differently on another
processor, so its trajectories are exact only where they were measured: this test compares a short compiled run
(one learner, and a population of two) with the numbers stored for this processor model and stack, and skips,
saying so, on any other. COPLAY_WRITE_REFERENCE=1 stores the numbers of the machine it runs on.
"""

import json
import os
from pathlib import Path

import pytest

from tests.test_population import protocol

REFERENCE = Path(__file__).parent / "data" / "compiled_reference.json"
SHORT = """
name = "compiled-reference"
[sac]
reward_scale = 0.1
[[steps]]
kind = "train"
trials = 3
updates_per_frame = 1
[[steps]]
kind = "offline"
updates = 2000
[[steps]]
kind = "test"
trials = 4
"""


def processor() -> dict[str, str]:
    """The processor's model name and the vector extensions inductor's kernels are built for."""
    text = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    fields = dict(line.split(":", 1) for line in text.splitlines() if ":" in line)
    fields = {k.strip(): v.strip() for k, v in fields.items()}
    isa = sorted(f for f in fields.get("flags", "").split() if f.startswith(("avx", "fma", "amx", "sse4")))
    return {"model": fields.get("model name", "unknown"), "isa": " ".join(isa)}


def versions() -> dict[str, str]:
    import mujoco
    import torch
    import torchrl

    return {"mujoco": mujoco.__version__, "torch": torch.__version__, "torchrl": torchrl.__version__}


@pytest.mark.slow
def test_compiled_runs_give_the_numbers_stored_for_this_processor():
    from trainers.launch import new_population, new_run
    from trainers.runner import run_lockstep

    here = {"processor": processor(), "versions": versions()}
    stored = json.loads(REFERENCE.read_text())
    writing = bool(os.environ.get("COPLAY_WRITE_REFERENCE"))
    # Checked before the runs: they take minutes, and on another processor nothing they give can be compared.
    if not writing and (here["processor"] != stored["processor"] or here["versions"] != stored["versions"]):
        pytest.skip(
            f"the compiled reference was measured on {stored['processor']} with {stored['versions']}; this is "
            f"{here['processor']} with {here['versions']}: compiled runs are exact only there"
        )
    setup = {"partner": "scripted:intermediate", "compile": True, "progress": False}
    alone = new_run(protocol(SHORT), None, seed=7, **setup)
    assert next(iter(alone.learners.values())).learner.compiled
    measured = {
        **here,
        "alone": [(r["score"], r["agent_updates"]) for r in alone.run()],
        "population": [
            [(r["score"], r["agent_updates"]) for r in history]
            for history in run_lockstep(new_population(protocol(SHORT), [None, None], seed=7, **setup))
        ],
    }
    measured = json.loads(json.dumps(measured))  # tuples as JSON lists, as stored
    if writing:
        REFERENCE.write_text(json.dumps(measured, indent=1) + "\n")
        stored = measured
    assert measured["alone"] == stored["alone"], "the compiled learner's run changed"
    assert measured["population"] == stored["population"], "the compiled population's runs changed"
