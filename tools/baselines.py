"""Train, evaluate and table the benchmark's baselines over many seeds, for each named learner: one command.

    python tools/baselines.py --out baselines                 # everything: 10 seeds from 100, both learners
    python tools/baselines.py --out baselines --only table    # the table and figure again from what is there

It runs, as a user would, and skipping whatever an earlier call already finished (so it resumes):

1. ``coplay train --protocol benchmark --population N --seed S --learner L`` next to ``scripted:expert``, next
   to ``personas:all`` and as self-play (``--seat both``), and ``coplay train --protocol pretrain`` (the
   study's pre-training, ``--reward-scale 0.1``), for each learner L;
2. the behaviour-cloned expert per seed (``coplay play ... --record``, then ``coplay fit-proxy``);
3. ``coplay evaluate`` of every tilt_x agent on eval-v1, and of ``scripted:expert`` as the reference;
4. ``OUT/baselines.md`` and ``OUT/baselines.json``: per baseline and learner, how many seeds passed their final
   test with their training partner (8 of 10 or more) and how many later fell below 5 of 10 after a pass; on
   eval-v1 the success per seed (median and interquartile range), the IQM over seeds and partners with its
   interval (the bootstrap stratified by seed and partner), and the probability of improvement between every
   pair of methods; ``OUT/curves.png``, each baseline's test curve with its band over seeds.
"""

from __future__ import annotations

import argparse
import itertools
import json
import subprocess
import sys
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from coplay.benchmark import stats
from trainers.config import LEARNERS

# name -> the `coplay train` options of that baseline (all with --protocol benchmark, but the pre-training).
TRAINED = {
    "expert": ["--protocol", "benchmark", "--partner", "scripted:expert"],
    "personas": ["--protocol", "benchmark", "--partner", "personas:all"],
    "self-play": ["--protocol", "benchmark", "--seat", "both"],
    "pretrain": ["--protocol", "pretrain", "--reward-scale", "0.1"],
}
LABELS = {
    "expert": "SAC next to the expert",
    "personas": "SAC, a training persona drawn per trial",
    "self-play": "SAC self-play",
    "pretrain": "the study's pre-training (8 expert trials, 30,000 updates)",
    "bc": "behaviour-cloned expert",
}
EVALUATED = ("expert", "personas", "self-play", "bc")  # the benchmark's baselines (eval-v1)
PASS, FALL = 0.8, 0.5


def coplay(*argv: str) -> list[str]:
    return [sys.executable, "-m", "coplay.cli", *argv]


def run(command: list[str], log: Path) -> None:
    log.parent.mkdir(parents=True, exist_ok=True)
    shown = "coplay " + " ".join(command[3:])
    print("$", shown, f"> {log}", flush=True)
    with log.open("w") as out:
        done = subprocess.run(command, stdout=out, stderr=subprocess.STDOUT, check=False)
    if done.returncode:
        raise SystemExit(f"{shown} failed ({done.returncode}): see {log}")


def seed_folder(root: Path, learner: str, baseline: str, seed: int) -> Path:
    return root / learner / baseline / f"s{seed}"


def train_jobs(
    root: Path, learners: Sequence[str], seeds: Sequence[int], baselines: Sequence[str]
) -> list[tuple[list[str], Path]]:
    jobs = []
    for learner, baseline in itertools.product(learners, baselines):
        options = TRAINED[baseline]
        folder = root / learner / baseline
        if all((seed_folder(root, learner, baseline, s) / "run.json").exists() for s in seeds):
            continue
        command = coplay("train", *options, "--learner", learner, "--population", str(len(seeds)),
                         "--seed", str(seeds[0]), "--out", str(folder), "--no-progress")  # fmt: skip
        jobs.append((command, folder.with_suffix(".log")))
    return jobs


def bc_jobs(root: Path, seeds: Sequence[int]) -> list[list[tuple[list[str], Path]]]:
    jobs = []
    for seed in seeds:
        folder = root / "bc" / f"s{seed}"
        if (folder / "bc.pt").exists():
            continue
        record = coplay("play", "--tilt-x", "scripted:expert", "--tilt-y", "scripted:expert", "--trials", "30",
                        "--seed", str(seed), "--record", str(folder / "recording"))  # fmt: skip
        fit = coplay("fit-proxy", str(folder / "recording"), "--seat", "tilt_x", "--seed", str(seed),
                     "-o", str(folder / "bc.pt"))  # fmt: skip
        jobs.append([(record, folder / "record.log"), (fit, folder / "fit.log")])
    return jobs


def agents(root: Path, learners: Sequence[str], seeds: Sequence[int]) -> dict[tuple[str, str, int], str]:
    """(learner, baseline, seed) -> the agent spec evaluate plays; bc's learner is "-"."""
    found = {}
    for learner, baseline, seed in itertools.product(learners, ("expert", "personas", "self-play"), seeds):
        found[(learner, baseline, seed)] = f"learned:{seed_folder(root, learner, baseline, seed) / 'agent-tilt_x.pt'}"
    for seed in seeds:
        found[("-", "bc", seed)] = f"proxy:{root / 'bc' / f's{seed}' / 'bc.pt'}"
    return found


def evaluation_folder(root: Path, key: tuple[str, str, int]) -> Path:
    learner, baseline, seed = key
    return (
        root / "evaluations" / f"{baseline}-{learner}-s{seed}"
        if learner != "-"
        else root / "evaluations" / (f"bc-s{seed}")
    )


def evaluate_jobs(
    root: Path, specs: dict[tuple[str, str, int], str], trials: int | None
) -> list[tuple[list[str], Path]]:
    per_partner = ["--trials", str(trials)] if trials else []
    jobs = []
    reference = root / "evaluations" / "expert"
    if not (reference / "evaluation.json").exists():
        jobs.append((coplay("evaluate", "scripted:expert", "--seat", "tilt_x", "--out", str(reference),
                            "--no-progress", *per_partner), reference.with_suffix(".log")))  # fmt: skip
    for key, spec in specs.items():
        folder = evaluation_folder(root, key)
        if not (folder / "evaluation.json").exists():
            jobs.append((coplay("evaluate", spec, "--seat", "tilt_x", "--out", str(folder), "--no-progress",
                                *per_partner), folder.with_suffix(".log")))  # fmt: skip
    return jobs


def pool(jobs: Sequence[Any], workers: int) -> None:
    def one(job: Any) -> None:
        for command, log in job if isinstance(job, list) else [job]:
            run(command, log)

    with ThreadPoolExecutor(max_workers=workers) as executor:
        for future in [executor.submit(one, job) for job in jobs]:
            future.result()


# -- the table --------------------------------------------------------------------------------------------------
def tests(folder: Path) -> list[float]:
    """The success rate of each test of the learner with its training partner, in order."""
    trials = pd.read_csv(folder / "trials.csv")
    mine = trials[(trials["kind"] == "test") & (trials["agent"] == "learner")]
    return [float(group["success"].mean()) for _, group in mine.groupby("step", sort=True)]


def training_row(root: Path, learner: str, baseline: str, seeds: Sequence[int]) -> dict[str, Any]:
    finals, fell = [], 0
    for seed in seeds:
        rates = tests(seed_folder(root, learner, baseline, seed))
        finals.append(rates[-1])
        passed = [i for i, rate in enumerate(rates) if rate >= PASS]
        fell += bool(passed) and any(rate < FALL for rate in rates[passed[0] + 1 :])
    return {"final_tests": finals, "passed": sum(f >= PASS for f in finals), "fell_after_pass": fell}


def evaluation(root: Path, key: tuple[str, str, int]) -> dict[str, Any]:
    return json.loads((evaluation_folder(root, key) / "evaluation.json").read_text())


def by_partner(records: Sequence[dict[str, Any]]) -> dict[str, np.ndarray]:
    """Each partner's scores, every seed's trials pooled."""
    pooled: dict[str, list[float]] = {}
    for record in records:
        for partner in record["partners"]:
            pooled.setdefault(partner["name"], []).extend(partner["scores"])
    return {name: np.asarray(scores) for name, scores in pooled.items()}


def evaluation_row(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    success = np.array([r["overall"]["success"] for r in records])
    strata = [np.asarray(p["scores"], dtype=float) for r in records for p in r["partners"]]
    q1, median, q3 = np.percentile(success, [25, 50, 75])
    return {
        "success_per_seed": success.tolist(),
        "success_median": float(median),
        "success_iqr": float(q3 - q1),
        "mean_score": float(np.mean([r["overall"]["mean_score"] for r in records])),
        "iqm": float(stats.iqm(np.concatenate(strata))),
        "iqm_ci95": list(stats.pooled_bootstrap_ci(strata, stats.iqm)),
    }


def improvement(x: Sequence[dict[str, Any]], y: Sequence[dict[str, Any]]) -> tuple[float, tuple[float, float]]:
    xs, ys = by_partner(x), by_partner(y)
    names = sorted(xs)
    return stats.probability_of_improvement([xs[n] for n in names], [ys[n] for n in names])


def table(root: Path, learners: Sequence[str], seeds: Sequence[int], baselines: Sequence[str]) -> dict[str, Any]:
    methods: dict[str, list[dict[str, Any]]] = {"scripted:expert": [json.loads(
        (root / "evaluations" / "expert" / "evaluation.json").read_text())]}  # fmt: skip
    rows = []
    for learner, baseline in itertools.product(learners, baselines):
        row = {"learner": learner, "baseline": baseline, **training_row(root, learner, baseline, seeds)}
        if baseline in EVALUATED:
            records = [evaluation(root, (learner, baseline, s)) for s in seeds]
            methods[f"{baseline} ({learner})"] = records
            row.update(evaluation_row(records))
        rows.append(row)
    bc = [evaluation(root, ("-", "bc", s)) for s in seeds]
    methods["bc"] = bc
    rows.append({"learner": "-", "baseline": "bc", **evaluation_row(bc)})
    names = list(methods)
    pairs = {}
    for a, b in itertools.permutations(names, 2):
        point, interval = improvement(methods[a], methods[b])
        pairs[f"{a} > {b}"] = {"p": point, "ci95": list(interval)}
    return {"seeds": list(seeds), "rows": rows, "improvement": pairs, "methods": names}


def markdown(result: dict[str, Any]) -> str:
    n = len(result["seeds"])
    lines = [
        f"Seeds {result['seeds'][0]} to {result['seeds'][-1]} ({n}); a seed passes with at least 8 of 10 successes "
        "in its final test next to its training partner.",
        "",
        "| baseline | learner | seeds passing | fell below 5/10 after a pass | eval-v1 success: median [IQR] "
        "| IQM over seeds and partners [95% CI] |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for row in result["rows"]:
        passing = f"{row['passed']}/{n}" if "passed" in row else "-"
        fell = str(row["fell_after_pass"]) if "fell_after_pass" in row else "-"
        if "success_median" in row:
            q = np.percentile(row["success_per_seed"], [25, 75])
            success = f"{row['success_median']:.0%} [{q[0]:.0%}, {q[1]:.0%}] (IQR {row['success_iqr'] * 100:.0f} pts)"
            iqm = f"{row['iqm']:.1f} [{row['iqm_ci95'][0]:.1f}, {row['iqm_ci95'][1]:.1f}]"
        else:
            success = iqm = "-"
        lines.append(f"| {LABELS[row['baseline']]} | {row['learner']} | {passing} | {fell} | {success} | {iqm} |")
    names = result["methods"]
    lines += ["", "P(row scores more than column) on eval-v1, every seed's trials pooled per partner:", "",
              "| | " + " | ".join(names) + " |", "| --- |" + " --- |" * len(names)]  # fmt: skip
    for a in names:
        cells = ["-" if a == b else f"{result['improvement'][f'{a} > {b}']['p']:.2f}" for b in names]
        lines.append(f"| {a} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def curves(root: Path, learners: Sequence[str], seeds: Sequence[int], baselines: Sequence[str], path: Path) -> None:
    from coplay.core.plotting import pyplot, save
    from trainers.curves import curve_points

    plt = pyplot()
    fig, axes = plt.subplots(1, len(baselines), figsize=(4.2 * len(baselines), 3.8), dpi=100, sharey=True,
                             squeeze=False)  # fmt: skip
    axes = axes[0]
    for axis, baseline in zip(axes, baselines, strict=True):
        for learner in learners:
            runs = [pd.read_csv(seed_folder(root, learner, baseline, s) / "trials.csv") for s in seeds]
            points = [curve_points(r.to_dict("records")) for r in runs]
            length = min(len(p) for p in points)
            if length == 1:  # one test (the pre-training): every seed's result, not a curve
                finals = [p[0]["success_rate"] for p in points]
                x = learners.index(learner) + np.linspace(-0.15, 0.15, len(finals))
                axis.scatter(x, finals, label=f"{learner}: each seed's test")
                axis.set_xticks(range(len(learners)), learners)
                continue
            frames = np.mean([[p[i]["frames"] for i in range(length)] for p in points], axis=0)
            success = np.array([[p[i]["success_rate"] for i in range(length)] for p in points])
            low, mid, high = np.percentile(success, [25, 50, 75], axis=0)
            axis.plot(frames, mid, marker="o", label=f"{learner}: median over {len(seeds)} seeds")
            axis.fill_between(frames, low, high, alpha=0.2, label=f"{learner}: interquartile band")
        axis.set_title(LABELS[baseline], fontsize=9)
        axis.set_xlabel("learner" if baseline == "pretrain" else "frames of training play")
        axis.set_ylim(-0.02, 1.02)
        axis.grid(alpha=0.3)
    axes[0].set_ylabel("test success with the training partner")
    axes[0].legend(fontsize=7, loc="lower right")
    save(fig, path)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("baselines"))
    parser.add_argument("--seed", type=int, default=100, help="the first seed (default %(default)s)")
    parser.add_argument("--count", type=int, default=10, help="seeds per baseline (default %(default)s)")
    parser.add_argument("--learners", nargs="+", default=list(LEARNERS), choices=list(LEARNERS))
    parser.add_argument("--jobs", type=int, default=2, help="commands at once (default %(default)s)")
    parser.add_argument("--only", choices=("train", "bc", "evaluate", "table"))
    parser.add_argument("--trials", type=int, help="evaluation trials per partner (default: the suite's, 30)")
    parser.add_argument(
        "--baselines",
        nargs="+",
        choices=list(TRAINED),
        default=list(TRAINED),
        help="the trained baselines to run and table (default: all)",
    )
    args = parser.parse_args(argv)
    seeds = list(range(args.seed, args.seed + args.count))
    if args.only in (None, "train"):
        pool(train_jobs(args.out, args.learners, seeds, args.baselines), args.jobs)
    if args.only in (None, "bc"):
        pool(bc_jobs(args.out, seeds), args.jobs)
    if args.only in (None, "evaluate"):
        specs = agents(args.out, args.learners, seeds)
        specs = {key: spec for key, spec in specs.items() if key[1] in (*args.baselines, "bc")}
        pool(evaluate_jobs(args.out, specs, args.trials), args.jobs)
    if args.only in (None, "table"):
        result = table(args.out, args.learners, seeds, args.baselines)
        (args.out / "baselines.json").write_text(json.dumps(result, indent=1))
        (args.out / "baselines.md").write_text(markdown(result))
        curves(args.out, args.learners, seeds, args.baselines, args.out / "curves.png")
        print(markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
