"""Draw what the learner did in runs that passed and runs that failed: docs/training.md's figure.

    python tools/why_runs_fail.py "paper (SAC v1)=runs/pretrain-paper" "robust (SAC v2)=runs/pretrain-robust" \
        -o docs/why_runs_fail.png

Each LABEL=FOLDER holds one run per seed (``coplay train --population K --out FOLDER``: FOLDER/sSEED), each with
the learner.csv every run writes. One column per folder: the mean Q estimate on the probed buffer rows, alpha,
and the policy's entropy against the gradient updates, a line per seed, solid where the run's final test passed
(8 of 10 or more) and dashed where it failed; the title counts both.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from coplay.core.plotting import pyplot, save

PASS = 0.8


def final_test(folder: Path) -> float:
    trials = pd.read_csv(folder / "trials.csv")
    tests = trials[(trials["kind"] == "test") & (trials["agent"] == "learner")]
    return float(tests[tests["step"] == tests["step"].max()]["success"].mean())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("groups", nargs="+", metavar="LABEL=FOLDER")
    parser.add_argument("-o", "--output", type=Path, default=Path("why_runs_fail.png"))
    args = parser.parse_args()
    groups = [group.split("=", 1) for group in args.groups]
    plt = pyplot()
    rows = ("q_mean", "alpha", "entropy")
    fig, axes = plt.subplots(len(rows), len(groups), figsize=(5.2 * len(groups), 8.5), dpi=100, squeeze=False)
    for column, (label, folder) in enumerate(groups):
        runs = sorted(p for p in Path(folder).iterdir() if (p / "learner.csv").exists())
        passed = 0
        for run in runs:
            probes = pd.read_csv(run / "learner.csv")
            ok = final_test(run) >= PASS
            passed += ok
            style = {"linestyle": "-" if ok else "--", "color": "tab:green" if ok else "tab:red", "alpha": 0.8}
            for row, name in enumerate(rows):
                axes[row][column].plot(probes["updates"], probes[name], linewidth=1.2, **style)
        axes[0][column].set_title(f"{label}: {passed} of {len(runs)} passed (solid), {len(runs) - passed} failed")
        for row, name in enumerate(rows):
            axis = axes[row][column]
            axis.set_ylabel({"q_mean": "mean Q (probed rows)", "alpha": "alpha", "entropy": "entropy (nats)"}[name])
            if name == "alpha":
                axis.set_yscale("log")
            axis.grid(alpha=0.3)
        axes[-1][column].set_xlabel("gradient updates")
    fig.tight_layout()
    save(fig, args.output)
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
