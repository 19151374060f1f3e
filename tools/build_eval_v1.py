"""Build the files of the eval-v1 suite and measure its ladder; what it writes ships in the package.

Run once when eval-v1 is made, in this order (each step reads what the one before wrote):

    python tools/build_eval_v1.py recordings   # slow-hand next to scripted:expert, 30 trials per seat
    python tools/build_eval_v1.py proxies      # a proxy cloned from each seat's recording
    python tools/build_eval_v1.py agents RUN_TILT_X RUN_TILT_Y
                                               # the frozen SAC agents, from two `coplay train` runs
    python tools/build_eval_v1.py ladder       # every member next to scripted:expert: written into the TOML

The agents are trained by

    coplay train --protocol eval-v1-agents --partner waypoint:noise=1.0 --seat tilt_x --seed 160 --out RUN_TILT_X
    coplay train --protocol eval-v1-agents --partner waypoint:noise=1.0 --seat tilt_y --seed 161 --out RUN_TILT_Y

A shipped agent keeps what playing it needs (the actor and its settings) and drops the trainer's state (the
replay buffer, the critics: 74 MB), which `learned:` never reads. Changing any of these files after eval-v1 has
been published makes a new suite version, never a new eval-v1.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import torch

from coplay.benchmark.ladder import LADDER_TASK, expert_results, rank
from coplay.benchmark.suite import load_suite
from coplay.env import SEATS, other_seat
from coplay.play import run_trials
from coplay.play.recording import Recorder
from coplay.tasks import get_task
from partners.proxy import ProxyPartner
from partners.scripted import ScriptedHuman

SUITE_FILE = Path(__file__).resolve().parents[1] / "coplay" / "benchmark" / "suites" / "eval-v1.toml"
FOLDER = SUITE_FILE.with_suffix("")  # eval-v1/: the suite's files
RECORDED = "slow-hand"  # the persona the proxies are cloned from
RECORDING_TRIALS = 30
RECORDING_SEEDS = {"tilt_x": 16101, "tilt_y": 16102}  # not the suite's seed: the proxy never saw its trials
PROXY_SEED = 16
TRAINED_BY = ("protocol", "seed", "seats", "coplay_version")  # from the run's run.json


def recording_folder(seat: str) -> Path:
    return FOLDER / "recordings" / f"{RECORDED}-{seat}"


def record() -> None:
    suite, config = load_suite(SUITE_FILE), get_task(LADDER_TASK).config
    persona = suite.personas()[RECORDED]
    for seat in SEATS:
        folder = recording_folder(seat)
        if folder.exists():
            sys.exit(f"{folder} exists: delete it to record it again")
        partners = {
            seat: ScriptedHuman(persona, config=config),
            other_seat(seat): ScriptedHuman("expert", config=config),
        }
        recorder = Recorder(folder, config=config, partners=partners, participant=RECORDED,
                            notes=f"eval-v1: {RECORDED} in {seat} next to scripted:expert")  # fmt: skip
        env = get_task(LADDER_TASK).make_env()
        results = run_trials(env, partners, RECORDING_TRIALS, seed=RECORDING_SEEDS[seat], recorder=recorder)
        success = sum(r.success for r in results) / len(results)
        print(f"recorded {folder}: {len(results)} trials, success {success:.0%}")


def proxies() -> None:
    for seat in SEATS:
        proxy = ProxyPartner.fit([recording_folder(seat)], seat, history=3, epochs=60, seed=PROXY_SEED,
                                 name=f"proxy-{RECORDED}")  # fmt: skip
        path = proxy.save(FOLDER / f"proxy-{RECORDED}-{seat}.pt")
        print(f"wrote {path} ({path.stat().st_size / 1e3:.0f} kB)")


def agents(runs: list[str]) -> None:
    for seat, run in zip(SEATS, runs, strict=True):
        source = Path(run) / f"agent-{seat}.pt"
        payload = torch.load(source, weights_only=True, map_location="cpu")
        payload["trainer"] = None  # the learner's state, for training on: playing never reads it
        run_record = json.loads((Path(run) / "run.json").read_text())
        payload["extra"] = {**payload.get("extra", {}), "trained_by": {key: run_record[key] for key in TRAINED_BY}}
        path = FOLDER / f"sac-noisy-waypoint-{seat}.pt"
        torch.save(payload, path)
        print(f"wrote {path} ({path.stat().st_size / 1e3:.0f} kB) from {source}")


def measured_ladder() -> dict[str, dict[str, tuple[int, float, float]]]:
    """Each partner's (rung, success, mean score) per seat, next to scripted:expert: the suite's rule."""
    suite = load_suite(SUITE_FILE)
    ladder: dict[str, dict[str, tuple[int, float, float]]] = {}
    for seat in SEATS:
        measured = []
        for member in suite.members(seat):
            success, score = expert_results(suite, member)
            measured.append((member.name, success, score))
            print(f"{seat} {member.name:<20} success {success:.0%} score {score:.1f}", flush=True)
        rungs = rank(measured)
        for name, success, score in measured:
            ladder.setdefault(name, {})[seat] = (rungs[name], round(success, 4), round(score, 2))
    return ladder


def write_ladder(ladder: dict[str, dict[str, tuple[int, float, float]]]) -> None:
    """Each ``[[partners]]`` entry's ``ladder = ...`` line, replaced or added after its ``name``."""
    text = SUITE_FILE.read_text()
    text = re.sub(r"^ladder = .*\n", "", text, flags=re.MULTILINE)
    for name, seats in ladder.items():
        cells = ", ".join(f"{seat} = [{rung}, {success}, {score}]" for seat, (rung, success, score) in seats.items())
        text, found = re.subn(rf'^(\[\[partners\]\]\nname = "{re.escape(name)}"\n)', rf"\1ladder = {{ {cells} }}\n",
                              text, flags=re.MULTILINE)  # fmt: skip
        if found != 1:
            sys.exit(f"{SUITE_FILE}: no [[partners]] entry that starts with name = {name!r}")
    SUITE_FILE.write_text(text)
    print(f"wrote the ladder into {SUITE_FILE}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("step", choices=("recordings", "proxies", "agents", "ladder"))
    parser.add_argument("runs", nargs="*", help="agents: the tilt_x run folder, then the tilt_y one")
    args = parser.parse_args()
    if args.step == "agents" and len(args.runs) != 2:
        parser.error("agents takes two run folders: the tilt_x run, then the tilt_y run")
    if args.step == "recordings":
        record()
    elif args.step == "proxies":
        proxies()
    elif args.step == "agents":
        agents(args.runs)
    else:
        write_ladder(measured_ladder())


if __name__ == "__main__":
    main()
