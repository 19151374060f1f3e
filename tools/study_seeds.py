"""Run shipped studies over several study seeds and table the paper's findings per seed: one command.

    python tools/study_seeds.py --out runs/study-seeds                          # paper and paper-adaptive, seeds 0-2
    python tools/study_seeds.py --out runs/study-seeds --learner paper --seeds 0 1 2 3 4
    python tools/study_seeds.py --out runs/study-seeds --only table             # the table again from what is there

For each config and seed it writes ``OUT/CONFIG-LEARNER-sSEED.toml``, the shipped config with its ``seed`` (the
study's and the cross-play's) set to SEED and ``learner`` set, and runs ``coplay study`` on it into the folder of
the same name, as a user would; a study already finished there is skipped and an interrupted one continues. Then
``OUT/findings.md`` and ``OUT/findings.json``: per config, every finding of ``coplay.analysis.findings`` judged in
each seed's study, and whether it holds in all of them (the only sense in which a finding is reproduced).
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from pathlib import Path

from coplay.analysis.findings import findings_table
from coplay.analysis.study_config import config_path, shipped
from trainers.config import LEARNERS


def seeded_config(config: str, seed: int, learner: str) -> tuple[str, str]:
    """The name and text of a shipped config with this seed and learner."""
    text = config_path(config).read_text()
    match = re.search(r'^name = "([^"]+)"', text, flags=re.M)
    if not match:
        raise SystemExit(f"{config}: the config has no name line")
    name = f"{match.group(1)}-{learner}-s{seed}"
    text = text.replace(match.group(0), f'name = "{name}"\nlearner = "{learner}"', 1)
    text, seeds = re.subn(r"^seed = \d+", f"seed = {seed}", text, flags=re.M)  # the study's and [crossplay]'s
    if seeds == 0:
        raise SystemExit(f"{config}: the config sets no seed")
    return name, text


def finished(folder: Path) -> bool:
    study = folder / "study.json"
    return (folder / "report.html").exists() and "total" in json.loads(study.read_text()).get("seconds", {})


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--config", action="append", choices=shipped(), help="default: paper and paper-adaptive")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--learner", choices=sorted(LEARNERS), default="robust")
    parser.add_argument("--only", choices=["table"], help="only write the table from the studies already there")
    args = parser.parse_args(argv)
    configs = args.config or ["paper", "paper-adaptive"]
    args.out.mkdir(parents=True, exist_ok=True)
    folders: dict[str, list[Path]] = {config: [] for config in configs}
    for seed in args.seeds:
        for config in configs:
            name, text = seeded_config(config, seed, args.learner)
            folder = args.out / name
            folders[config].append(folder)
            if args.only or (folder.exists() and finished(folder)):
                continue
            (args.out / f"{name}.toml").write_text(text)
            began = time.perf_counter()
            print(f"coplay study --config {name}.toml", flush=True)
            command = ["coplay", "study", "--config", str(args.out / f"{name}.toml"), "--out", str(folder)]
            subprocess.run([*command, "--no-progress"], check=True)
            print(f"  {name}: {time.perf_counter() - began:.0f} s", flush=True)
    lines, data = [], {}
    for config, studies in folders.items():
        present = [f for f in studies if (f / "study.json").exists()]
        if not present:
            continue
        table, rows = findings_table(present)
        lines += [f"## {config}, learner {args.learner}, seeds {[int(f.name.rsplit('-s', 1)[1]) for f in present]}",
                  "", table]  # fmt: skip
        data[config] = rows
    (args.out / "findings.md").write_text("\n".join(lines))
    (args.out / "findings.json").write_text(json.dumps(data, indent=1) + "\n")
    print(f"{args.out / 'findings.md'}, {args.out / 'findings.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
