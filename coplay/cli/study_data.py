"""``coplay study-data``: an online study's database as tidy tables (Parquet and CSV) and a datasheet."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from coplay.core.errors import ConfigError


def add_parser(commands: Any) -> None:
    data = commands.add_parser(
        "study-data",
        help="an online study's data as tidy tables: participants, trials, answers, events, and a datasheet",
        description="Export the study served into OUT (its database, OUT/study.sqlite, or --db URL) to DIR: each "
        "table as Parquet and CSV, and datasheet.json. Excluded and departed participants are kept, flagged.",
    )
    data.add_argument("out", help="the study's folder (coplay serve --study's --out)")
    data.add_argument("--export", required=True, metavar="DIR", help="where the tables go")
    data.add_argument("--db", metavar="URL", help="the database's URL instead of OUT/study.sqlite")
    data.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from coplay.online.database import DATABASE_FILE
    from coplay.online.export import export

    url = args.db
    if url is None:
        file = Path(args.out) / DATABASE_FILE
        if not file.is_file():
            raise ConfigError(f"{args.out}: no {DATABASE_FILE} (give the study's --out, or --db URL)")
        url = f"sqlite:///{file.resolve()}"
    sheet = export(url, args.export)
    rows = {name: table["rows"] for name, table in sheet["tables"].items()}
    print(f"coplay study-data: {args.export}: " + ", ".join(f"{n} {name}" for name, n in rows.items()), file=sys.stderr)
    print(json.dumps({"export": str(args.export), "rows": rows,
                      "exclusions_by_reason": sheet["exclusions_by_reason"]}))  # fmt: skip
    return 0
