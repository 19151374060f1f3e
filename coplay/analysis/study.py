"""``coplay study``: the paper's whole study in simulation, scripted personas as its participants.

From a config (``coplay.analysis.study_config``) it runs, in ``out``:

1. the training runs, in parallel over processes (or Ray tasks, ``ray``):
   the pilot, the pilot group (agents S1..S10), the expert's agent, the
   pre-trained agent, and, once that exists, co-learning per participant
   starting from it;
2. the cross-play test: each co-learning participant with their own agent
   first and last and the listed agents (S1, S5, S7, the expert's) between;
3. the test-drive of every agent, against the pre-trained one;
4. ``report.html`` over all of it.

Every training run checkpoints itself, so running the same config into the
same folder again continues where it stopped and skips what is finished.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Protocol

from coplay.analysis.study_config import Run, StudyConfig
from coplay.core.errors import FileError, OutputExistsError
from coplay.core.files import read_text, write_atomic
from coplay.env import other_seat

STUDY_FILE = "study.json"


def _agent_file(out: Path, run: Run, seat: str) -> Path:
    return out / run.folder / f"agent-{seat}.pt"


def _train_one(
    run: Run, start: Path | None, out: str, seat: str, preset: str, sac: dict[str, Any], compile: bool, learner: str
) -> tuple[str, float]:
    """One training run (in a worker process): how it went (new, resumed, done) and its wall time."""
    import logging

    from trainers.launch import one_thread, train
    from trainers.protocol import load_protocol

    one_thread()  # one core per run: the networks are small and the runs are many
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # a worker imports TorchRL anew: no line per buffer
    began = time.perf_counter()
    how = train(
        load_protocol(run.protocol), Path(out) / run.folder, seat=seat, partner=run.partner, start=start,
        seed=run.seed, preset=preset, sac=sac, compile=compile, progress=False,
        learner=None if start else learner,  # an agent started from continues as the learner it is
    )  # fmt: skip
    return how, time.perf_counter() - began


def _train_group(
    group: tuple[Run, ...],
    start: Path | None,
    out: str,
    seat: str,
    preset: str,
    sac: dict[str, Any],
    compile: bool,
    learner: str,
) -> tuple[list[str], float]:
    """Runs of one protocol (in one worker process), played in lockstep with one population learner."""
    import logging

    from trainers.launch import one_thread, train_together
    from trainers.protocol import load_protocol

    one_thread()
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    began = time.perf_counter()
    setups = [
        (load_protocol(run.protocol), Path(out) / run.folder,
         {"seat": seat, "partner": run.partner, "start": start, "seed": run.seed, "preset": preset, "sac": sac,
          "learner": None if start else learner, "progress": False})
        for run in group
    ]  # fmt: skip
    hows = train_together(setups, compile=compile)
    return hows, time.perf_counter() - began


def _units(config: StudyConfig) -> list[tuple[Run, ...]]:
    """What is trained together: with ``population``, the runs of each part of several participants (one
    protocol, one start) in one group; otherwise every run on its own."""
    if not config.population:
        return [(run,) for run in config.runs]
    parts: dict[str, list[Run]] = {}
    for run in config.runs:
        parts.setdefault(run.part, []).append(run)
    return [tuple(runs) for runs in parts.values()]


def _check_folder(config: StudyConfig, out: Path) -> None:
    """A folder holds one study: the same config may continue it, another may not overwrite it."""
    path = out / STUDY_FILE
    if path.exists():
        before = read_text(path, "study file", json.loads, corrupt=(json.JSONDecodeError,),
                           problem="not valid JSON (not a coplay study's folder?)", error=FileError)  # fmt: skip
        if not isinstance(before, dict) or before.get("config_text") != config.text:
            source = before.get("config_source") if isinstance(before, dict) else None
            raise OutputExistsError(f"{out} holds a study of another config ({source}): choose another --out")


def _practised(config: StudyConfig, out: Path) -> dict[str, str]:
    """The cross-play's participants: an adaptive person comes as co-learning left them (practised, adapted)."""
    person_seat = other_seat(config.seat)
    folders = {r.agent: r.folder for r in config.runs if r.part == "co_learning"}
    people = {}
    for name, spec in config.participants.items():
        learnt = out / folders[name] / f"partner-{person_seat}.json"
        people[name] = f"{spec}:from={learnt}" if spec.startswith("adaptive:") else spec
    return people


def _write_state(out: Path, config: StudyConfig, state: dict[str, Any]) -> None:
    from coplay.core.version import __version__, stack_versions

    facts = {
        "config_source": config.source, "config_text": config.text, "coplay_version": __version__,
        "versions": stack_versions(),
        "agents": {r.agent: {"folder": r.folder, "protocol": r.protocol, "partner": r.partner, "seed": r.seed,
                             "start_from": r.start_from} for r in config.runs},
        **state,
    }  # fmt: skip
    write_atomic(out / STUDY_FILE, json.dumps(facts, indent=1))


class Runs(Protocol):
    """Where training runs are run: ``submit`` starts one and gives its ``Future``; ``slots`` is how many to
    keep submitted at once (``None``: every one that is ready)."""

    slots: int | None

    def submit(self, name: str, fn: Callable[..., Any], /, *args: Any) -> Future: ...

    def close(self) -> None: ...


class Processes:
    """``jobs`` spawned worker processes on this machine (without ``--ray``)."""

    def __init__(self, jobs: int) -> None:
        self.slots: int | None = jobs
        # A fresh interpreter per worker: no forked torch threads or open files.
        self._pool = ProcessPoolExecutor(jobs, mp_context=get_context("spawn"))

    def submit(self, name: str, fn: Callable[..., Any], /, *args: Any) -> Future:
        return self._pool.submit(fn, *args)

    def close(self) -> None:
        self._pool.shutdown()


def _train_all(config: StudyConfig, out: Path, runs: Runs, say: Callable[[str], None], progress: bool) -> dict:
    """Every training run, each as soon as the run it starts from is done; {agent: facts}.

    A failed run stops the study with its own error once the runs in progress have ended (none is started
    after it). The bar counts the runs done, running and failed.
    """
    from tqdm import tqdm

    done: dict[str, dict[str, Any]] = {}
    failed: list[tuple[tuple[Run, ...], BaseException]] = []
    needed = {run.start_from for run in config.runs}
    # What others start from goes first.
    waiting = sorted(_units(config), key=lambda unit: not any(run.agent in needed for run in unit))
    bar = tqdm(total=len(config.runs), desc="training runs", unit="run", disable=not progress)
    out = out.resolve()  # the workers may not share this process's working folder
    arguments = (str(out), config.seat, config.preset, config.sac, config.compile, config.learner)
    running: dict[Future, tuple[Run, ...]] = {}

    def show(refresh: bool = True) -> None:
        busy = sum(len(unit) for unit in running.values())
        failures = sum(len(unit) for unit, _ in failed)
        bar.set_postfix_str(f"{len(done)} done, {busy} running, {failures} failed", refresh=refresh)

    def ready(unit: tuple[Run, ...]) -> bool:
        return all(run.start_from is None or run.start_from in done for run in unit)

    try:
        while (waiting and not failed) or running:
            for unit in [u for u in waiting if ready(u)]:
                if failed or (runs.slots is not None and len(running) >= runs.slots):
                    break
                waiting.remove(unit)
                first = unit[0]
                start = _agent_file(out, config.run(first.start_from), config.seat) if first.start_from else None
                if len(unit) == 1:
                    future = runs.submit(f"train {first.agent}", _train_one, first, start, *arguments)
                else:
                    name = f"train {first.part} ({len(unit)} runs together)"
                    future = runs.submit(name, _train_group, unit, start, *arguments)
                running[future] = unit
                show()
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in finished:
                unit = running.pop(future)
                try:
                    result, seconds = future.result()
                except Exception as error:
                    failed.append((unit, error))
                    show()
                    say(f"{', '.join(run.agent for run in unit)}: {unit[0].folder} failed: {error}")
                    continue
                hows = [result] if len(unit) == 1 else list(result)
                for run, how in zip(unit, hows, strict=True):
                    done[run.agent] = {"folder": run.folder, "how": how, "seconds": round(seconds, 1)}
                    if len(unit) > 1:
                        done[run.agent]["together_with"] = len(unit)
                show(refresh=False)
                bar.update(len(unit))
                said = {"done": "done", "resumed": f"resumed, trained in {seconds:.0f} s"}
                agents = ", ".join(run.agent for run in unit)
                together = f" ({len(unit)} runs together)" if len(unit) > 1 else ""
                say(f"{agents}: {said.get(hows[0], f'trained in {seconds:.0f} s')}{together}")
    finally:
        bar.close()
    if failed:
        if waiting:
            names = [run.agent for unit in waiting for run in unit]
            say(f"{len(names)} runs not started: {', '.join(names)}")
        raise failed[0][1]  # the first failed run's own error
    return done


def run_study(
    config: StudyConfig, out: str | Path, *, jobs: int | None = None, progress: bool = True, ray: str | None = None
) -> dict[str, Any]:
    """Run the whole study into ``out``; the facts written to ``out/study.json`` (wall times included).

    The training runs go to ``jobs`` processes here, or with ``ray`` to Ray tasks (``coplay.analysis.ray_runs``):
    ``"local"`` starts a local Ray of ``jobs`` CPUs for the study, any other address joins a running cluster
    (whose nodes must all see ``out``).
    """
    from coplay.analysis.crossplay_output import run_crossplay
    from coplay.analysis.report import build_report
    from coplay.analysis.testdrive_output import run_testdrive

    if ray is not None:
        from coplay.analysis.ray_runs import import_ray

        import_ray()  # a missing extra is said before anything is written
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _check_folder(config, out)
    jobs = jobs or config.jobs or os.cpu_count() or 1

    def say(text: str) -> None:
        print(f"coplay study: {text}", file=sys.stderr)

    runs: Runs
    if ray is None:
        runs, where = Processes(jobs), f"{jobs} processes"
    else:
        from coplay.analysis.ray_runs import RayTasks

        runs = RayTasks(ray, jobs)
        where = f"Ray ({ray}, {runs.cpus()} CPUs)"
    state: dict[str, Any] = {"jobs": jobs, "seconds": {}, **({"ray": ray} if ray is not None else {})}
    began = time.perf_counter()
    say(f"{config.name}: {len(config.runs)} training runs on {where} -> {out}")
    _write_state(out, config, state)
    try:
        state["runs"] = _train_all(config, out, runs, say, progress)
    finally:
        runs.close()
    state["seconds"]["training"] = round(time.perf_counter() - began, 1)
    _write_state(out, config, state)
    files = {r.agent: _agent_file(out, r, config.seat) for r in config.runs}
    if config.crossplay is not None:
        began_part = time.perf_counter()
        cp = config.crossplay
        agents = {name: f"learned:{files[name]}" for name in (*config.participants, *cp["agents"])}
        written = run_crossplay(
            agents, _practised(config, out), out / "crossplay", trials=cp["trials"], seat=config.seat, seed=cp["seed"],
            order=cp["order"], own={p: p for p in config.participants}, preset=config.preset, progress=progress,
        )  # fmt: skip
        state["seconds"]["crossplay"] = round(time.perf_counter() - began_part, 1)
        say(f"cross-play written to {written['summary'].parent}")
    if config.testdrive is not None:
        began_part = time.perf_counter()
        run_testdrive(files, out / "testdrive", reference=config.testdrive.get("reference"), progress=progress)
        state["seconds"]["testdrive"] = round(time.perf_counter() - began_part, 1)
        say(f"test-drive of {len(files)} agents written to {out / 'testdrive'}")
    (out / "report.html").write_text(build_report(out))
    state["seconds"]["total"] = round(time.perf_counter() - began, 1)
    _write_state(out, config, state)
    say(f"report: {out / 'report.html'}; {state['seconds']['total']:.0f} s in all")
    return state
