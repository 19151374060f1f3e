"""``coplay curves``: learning curves over training runs or recorded sessions."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from coplay.cli.arguments import check_output_folder, count
from coplay.core.errors import ConfigError


def add_parser(commands: Any) -> None:
    curves = commands.add_parser(
        "curves", help="learning curves over training runs or recorded sessions: success per block, test scores"
    )
    curves.add_argument("sources", nargs="+", metavar="[NAME=]DIR", help="training-run or recording folders")
    curves.add_argument("--out", required=True, metavar="DIR", help="output folder")
    curves.add_argument("--block", type=count, default=10, help="training trials per block (default %(default)s)")
    curves.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    named: dict[str, str] = {}
    for item in args.sources:
        name, sep, folder = item.partition("=")
        name, folder = (name, folder) if sep else (Path(item).name, item)
        if not name or not folder:
            raise ConfigError(f"{item!r}: give NAME=DIR or DIR")
        if name in named:
            raise ConfigError(f"two sources are named {name!r}: name them, as in NAME=DIR")
        named[name] = folder
    out = check_output_folder(args.out, "--out")
    import pandas as pd

    from coplay.analysis.curves import colearning_curve, history_of, plot_colearning_curve
    from trainers.curves import block_success, plot_runs

    histories: dict[str, Sequence[dict[str, Any]]] = {name: history_of(folder) for name, folder in named.items()}
    out.mkdir(parents=True, exist_ok=True)
    blocks = [{"source": n, "block": k + 1, "success": b} for n, h in histories.items()
              for k, b in enumerate(block_success(h, args.block))]  # fmt: skip
    pd.DataFrame(blocks).to_csv(out / "blocks.csv", index=False)
    curve = colearning_curve(histories, args.block)
    curve.to_csv(out / "colearning_curve.csv", index=False)
    written = [out / "blocks.csv", out / "colearning_curve.csv"]
    if not curve.empty:
        written.append(plot_colearning_curve(curve, out / "colearning_curve.png"))
    tests = plot_runs(histories, out / "test_curves.png", title="mean test score over training")
    written += [tests] if tests else []
    print(curve.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print("wrote " + ", ".join(str(p) for p in written))
    return 0
