"""``coplay report``: one self-contained HTML page of every result found in a folder."""

from __future__ import annotations

import argparse
from typing import Any

from coplay.cli.arguments import check_folder, check_output_file


def add_parser(commands: Any) -> None:
    report = commands.add_parser("report", help="one self-contained HTML page of every result found in a folder")
    report.add_argument(
        "folder",
        metavar="DIR",
        help="a folder of training runs, test-drives and cross-plays, or an online study's --out",
    )
    report.add_argument("-o", "--output", default="report.html", help="the HTML file (default %(default)s)")
    report.add_argument("--simulated", metavar="SIM", help="with an online study's folder: the same study played "
                        "by simulated people (coplay study-sim --out SIM), compared beside it")  # fmt: skip
    report.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    check_folder(args.folder, "DIR")
    output = check_output_file(args.output, "-o")
    from coplay.analysis.report import build_report

    if args.simulated:
        check_folder(args.simulated, "--simulated")
    page = build_report(args.folder, simulated=args.simulated)
    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text(page)
    print(f"wrote {output} ({len(page) / 1e6:.1f} MB, figures embedded)")
    return 0
