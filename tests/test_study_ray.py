"""coplay study --ray: the training runs as Ray tasks give what local processes give, a run whose worker is
killed is resumed from its own checkpoint, and without Ray the option says what to install."""

import importlib.util
import json
import os
import signal
import sys
import threading
import time
from concurrent.futures import Future
from pathlib import Path

import pandas as pd
import pytest
import torch

from coplay.analysis.study import _train_all
from coplay.analysis.study_config import config_path, load_study_config
from coplay.cli import main

needs_ray = pytest.mark.skipif(
    importlib.util.find_spec("ray") is None, reason='Ray is an optional extra: pip install -e ".[ray]"'
)
SMALL = config_path("small").parent / "small"
FOLDERS = ("pretrain", "pilot-group/S1", "co-learning/P1")


def tiny_protocol(name: str, trials: int, partner: str = "") -> str:
    """The small study's pretrain or pilot-group protocol shrunk further: what is compared does not depend on its
    size. Co-learning stays the small study's: the killed-worker test needs its second block to last seconds."""
    partner = f'partner = "{partner}"\n' if partner else ""
    return (f'name = "{name}"\nstart = "untrained"\n{partner}[[steps]]\nkind = "train"\ntrials = {trials}\n'
            '[[steps]]\nkind = "offline"\nupdates = 100\n[[steps]]\nkind = "test"\ntrials = 1\n')  # fmt: skip


def tiny_config(folder: Path) -> Path:
    """Three runs, one of them started from another: a tiny pre-trained agent, one pilot-group participant and
    one co-learning participant (the small study's protocol) who starts from the pre-trained agent."""
    (folder / "tiny-pretrain.toml").write_text(tiny_protocol("pretrain", 2, partner="scripted:expert"))
    (folder / "tiny-pilot-group.toml").write_text(tiny_protocol("pilot-group", 1))
    path = folder / "tiny.toml"
    path.write_text(
        f'name = "tiny"\njobs = 2\ncompile = false\n[sac]\nreward_scale = 0.1\n'
        f'[pilot_group]\nprotocol = "{folder}/tiny-pilot-group.toml"\nparticipants = ["S1"]\n'
        f'[pretrained]\nprotocol = "{folder}/tiny-pretrain.toml"\n'
        f'[co_learning]\nprotocol = "{SMALL}/co-learning.toml"\nparticipants = ["P1"]\n'
    )
    return path


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The tiny study with local processes (no Ray): its config and its folder. One process trains its runs one
    after another (--jobs 1: one interpreter started, not two); what a run gives does not depend on where."""
    folder = tmp_path_factory.mktemp("processes")
    config = tiny_config(folder)
    assert main(["study", "--config", str(config), "--out", str(folder / "study"), "--jobs", "1", "--no-progress"]) == 0
    return config, folder / "study"


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray of 2 CPUs for the module's studies, started as `--ray` starts one (RayTasks, "local") and
    shut down after them. A study run in a process already connected to Ray keeps that connection: each study
    here runs on this Ray, whose workers (each an interpreter that has imported torch) are started once."""
    from coplay.analysis.ray_runs import RayTasks

    # Ray starts its workers niced (its worker_niceness, 15 by default): beside the suite's other workers they got
    # a few percent of a core, and with a CPU hog beside the suite this file took 670 s (quiet: 130 s). The tests
    # compare results, not priorities, so this Ray's workers run at the suite's own priority.
    with pytest.MonkeyPatch.context() as env:
        env.setenv("RAY_worker_niceness", "0")
        ray = RayTasks("local", 2)
    assert ray.cpus() == 2
    yield ray
    ray.close()
    assert not ray.ray.is_initialized(), "the local Ray is shut down"


def assert_same_results(study: Path, reference: Path) -> None:
    for folder in FOLDERS:
        trials = pd.read_csv(study / folder / "trials.csv")
        assert trials.equals(pd.read_csv(reference / folder / "trials.csv")), f"{folder}: other games"
        mine, theirs = (torch.load(s / folder / "agent-tilt_x.pt", weights_only=False) for s in (study, reference))
        for name, weights in theirs["actor"].items():
            assert torch.equal(mine["actor"][name], weights), f"{folder}: another agent ({name})"


@needs_ray
@pytest.mark.slow
@pytest.mark.timeout(600)  # the study's limit, with room for a machine busy with other work
def test_runs_on_a_local_ray_give_what_local_processes_give(reference, local_ray, capsys):
    config, processes = reference
    out = processes.parent / "ray"
    capsys.readouterr()
    assert main(["study", "--config", str(config), "--out", str(out), "--ray", "--no-progress"]) == 0
    assert "3 training runs on Ray (local, 2 CPUs)" in capsys.readouterr().err
    study = json.loads((out / "study.json").read_text())
    assert study["ray"] == "local" and {run["how"] for run in study["runs"].values()} == {"new"}
    assert_same_results(out, processes)


def ancestors(pid: int) -> list[int]:
    chain = []
    while pid > 1:
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            break
        pid = int(stat.rpartition(")")[2].split()[1])  # the parent's pid: the field after the state
        chain.append(pid)
    return chain


def task_process(title: str, under: int) -> int | None:
    """The pid of the Ray worker under process ``under`` whose title (Ray's ``ray::TASK``) is ``title``."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            command = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        if command.split(b"\0")[0].strip() == f"ray::{title}".encode() and under in ancestors(int(entry.name)):
            return int(entry.name)
    return None


@needs_ray
@pytest.mark.slow
@pytest.mark.timeout(600)  # the only limit on the waits below: with both cores busy the study takes minutes
def test_a_run_whose_worker_is_killed_is_resumed_from_its_checkpoint(reference, local_ray):
    config, processes = reference
    out = processes.parent / "killed"
    run = out / "co-learning" / "P1"
    seen: list[int | str] = []  # the killed worker's pid, or why none was killed
    studying = threading.Event()

    def kill_p1() -> None:
        # P1 starts after the pre-trained agent: how long that takes depends on the machine's load, so the wait is
        # for the event (P1's first checkpoint while the study runs), not for a guessed number of seconds.
        while studying.is_set():
            time.sleep(0.05)
            if (run / "run.json").exists():  # written after run.pt, in each checkpoint
                facts = json.loads((run / "run.json").read_text())
                if facts["steps_done"] >= facts["steps"]:
                    seen.append("P1 ended before it could be killed")
                    return
                victim = task_process("train P1", under=os.getpid())  # the local Ray runs under this process
                if victim is not None:
                    os.kill(victim, signal.SIGKILL)  # mid-run: its first step checkpointed, its second under way
                    seen.append(victim)
                    return

    studying.set()
    killer = threading.Thread(target=kill_p1, daemon=True)
    killer.start()
    try:
        done = main(["study", "--config", str(config), "--out", str(out), "--ray", "--no-progress"])
    finally:
        studying.clear()
        killer.join()
    assert seen and isinstance(seen[0], int), seen or "P1's worker was never seen with its checkpoint written"
    assert done == 0
    runs = json.loads((out / "study.json").read_text())["runs"]
    assert runs["P1"]["how"] == "resumed", "the retried task went on from P1's run.pt"
    assert runs["pretrained"]["how"] == runs["S1"]["how"] == "new"
    assert_same_results(out, processes)


class CannedRuns:
    """A stand-in for where runs are run: each run's result made up, one of them an error; no training."""

    slots = 2

    def __init__(self, failing: str) -> None:
        self.failing, self.submitted = failing, []

    def submit(self, name, fn, /, *args):
        self.submitted.append(name)
        future: Future = Future()
        if name == f"train {self.failing}":
            future.set_exception(RuntimeError(f"{self.failing} broke"))
        else:
            future.set_result(("new", 1.0))
        return future

    def close(self):
        pass


def test_a_failed_run_stops_the_study_with_its_error_and_the_bar_counts_it(tmp_path, capsys):
    config = load_study_config(tiny_config(tmp_path))
    said = []
    runs = CannedRuns(failing="pretrained")
    with pytest.raises(RuntimeError, match="pretrained broke"):
        _train_all(config, tmp_path, runs, said.append, progress=True)
    assert runs.submitted == ["train pretrained", "train S1"], "P1 starts from the failed run: never started"
    assert "1 done, 0 running, 1 failed" in capsys.readouterr().err
    assert said[-1] == "1 runs not started: P1"

    runs = CannedRuns(failing="nobody")
    assert set(_train_all(config, tmp_path, runs, said.append, progress=True)) == {"pretrained", "S1", "P1"}
    assert "3 done, 0 running, 0 failed" in capsys.readouterr().err


def test_ray_without_the_extra_says_what_to_install(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails, as where the extra is not installed
    out = tmp_path / "study"
    assert main(["study", "--config", str(tiny_config(tmp_path)), "--out", str(out), "--ray", "--no-progress"]) == 2
    assert 'pip install -e ".[ray]"' in capsys.readouterr().err
    assert not out.exists(), "nothing written"
