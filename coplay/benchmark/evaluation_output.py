"""What ``coplay evaluate`` writes (``evaluation.json``, ``evaluation.csv``, ``evaluation.png``) and prints.

``evaluation.json`` (``FORMAT``, version ``FORMAT_VERSION``) holds every trial's score, so a later evaluation
can be compared with it trial by trial (``--against``: the probability of improvement). Every file is written
to a temporary name and renamed into place, ``evaluation.json`` last: a folder with one holds a whole
evaluation, whatever stopped the process. docs/evaluation.md describes every field.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from coplay.benchmark import stats
from coplay.benchmark.evaluate import Evaluation, MemberResult
from coplay.core.errors import ConfigError, FileError
from coplay.core.files import read_text, write_atomic
from coplay.core.plotting import FIGURE_LOCK, pyplot
from coplay.core.version import __version__, stack_versions

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "JSON_NAME",
    "check_baseline",
    "compare",
    "evaluation_record",
    "format_table",
    "load_evaluation",
    "table_rows",
    "write_evaluation",
]

FORMAT = "coplay-evaluation"
FORMAT_VERSION = 1
JSON_NAME, CSV_NAME, FIGURE_NAME = "evaluation.json", "evaluation.csv", "evaluation.png"
REQUIRED = ("format", "format_version", "agent", "seat", "task", "suite", "trials", "partners", "overall")
CSV_COLUMNS = ("partner", "kind", "rung", "success", "mean_score", "iqm", "ci95_low", "ci95_high", "n")
POI_COLUMNS = ("poi", "poi_low", "poi_high")


def _pair(interval: tuple[float, float]) -> list[float]:
    return [float(interval[0]), float(interval[1])]


def _partner_record(member: MemberResult) -> dict[str, Any]:
    scores = stats.scores_array(member.scores, f"the scores with {member.name}")
    return {
        "name": member.name,
        "kind": member.kind,
        "rung": member.rung,
        "description": member.description,
        "success": float(np.mean(member.successes)),
        "mean_score": float(stats.mean(scores)),
        "iqm": float(stats.iqm(scores)),
        "ci95": _pair(stats.bootstrap_ci(scores)),
        "n": member.n,
        "scores": list(member.scores),
        "successes": list(member.successes),
    }


def _overall(partners: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Every partner weighing the same: the mean over partners of their success and mean score; the IQM of all
    trials pooled (rliable's aggregate IQM); the interval by the bootstrap stratified by partner."""
    groups = [np.asarray(p["scores"], dtype=np.float64) for p in partners]
    return {
        "success": float(np.mean([p["success"] for p in partners])),
        "mean_score": float(np.mean([p["mean_score"] for p in partners])),
        "iqm": float(stats.iqm(np.concatenate(groups))),
        "ci95": _pair(stats.stratified_bootstrap_ci(groups)),
        "n": int(sum(len(g) for g in groups)),
        "partners": len(partners),
    }


def evaluation_record(evaluation: Evaluation) -> dict[str, Any]:
    """The contents of ``evaluation.json`` for ``evaluation``: who played where, and every statistic.

    Partners are listed by rung (easiest first), then by name.

    Args:
        evaluation: what ``evaluate`` returned.

    Returns:
        The record (docs/evaluation.md describes every field): the versions, agent, seat, task, suite, trials and
            bootstrap settings, each partner's success, mean score, IQM, 95% interval and trials, and the
            ``overall`` summary (every partner weighing the same).

    Raises:
        ConfigError: an evaluation that played no partner.
    """
    if not evaluation.members:
        raise ConfigError(f"the evaluation of {evaluation.agent} played no partner: nothing to summarise")
    members = sorted(evaluation.members, key=lambda m: (m.rung, m.name))
    partners = [_partner_record(member) for member in members]
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "coplay_version": __version__,
        "versions": stack_versions(),
        "agent": {"spec": evaluation.agent, "describe": evaluation.agent_description},
        "seat": evaluation.seat,
        "task": {"id": evaluation.task_id, "version": evaluation.task_version,
                 "description": evaluation.task_description},
        "suite": {"name": evaluation.suite, "version": evaluation.suite_version,
                  "description": evaluation.suite_description, "seed": evaluation.seed},
        "trials": evaluation.trials,
        "bootstrap": {"method": "percentile", "confidence": stats.CONFIDENCE, "resamples": stats.RESAMPLES,
                      "seed": stats.DEFAULT_SEED, "overall": "stratified by partner"},
        "partners": partners,
        "overall": _overall(partners),
    }  # fmt: skip


def _parse(text: str) -> Any:
    return json.loads(text)


def load_evaluation(path: str | Path) -> dict[str, Any]:
    """An ``evaluation.json`` (or the folder holding one); FileError naming the file if it is missing, not JSON,
    or not a coplay evaluation.

    Args:
        path: the file, or the folder ``coplay evaluate`` wrote it to.

    Returns:
        The record, as ``evaluation_record`` made it (with ``against`` where it was compared).

    Raises:
        FileError: a file that is missing or unreadable, not JSON, lacks a required field, is of another format
            or format version, or has a partner without a name or with scores that are not finite numbers.
    """
    path = Path(path)
    if path.is_dir():
        path = path / JSON_NAME
    data = read_text(path, "evaluation file", _parse, corrupt=(json.JSONDecodeError,), problem="not valid JSON")
    missing = [key for key in REQUIRED if key not in data] if isinstance(data, dict) else list(REQUIRED)
    if missing:
        raise FileError(f"{path}: not a coplay evaluation (it lacks {missing})")
    if data["format"] != FORMAT:
        raise FileError(f"{path}: not a coplay evaluation (its format is {data['format']!r}, not {FORMAT!r})")
    if data["format_version"] != FORMAT_VERSION:
        raise FileError(
            f"{path}: an evaluation of format version {data['format_version']}; this coplay reads {FORMAT_VERSION}"
        )
    partners = data["partners"]
    named = isinstance(partners, list) and all(isinstance(p, dict) and {"name", "scores"} <= set(p) for p in partners)
    if not named:
        raise FileError(f"{path}: not a coplay evaluation (its partners lack names or scores)")
    for partner in partners:
        try:
            stats.scores_array(partner["scores"], f"the scores with {partner['name']}")
        except ValueError as error:
            raise FileError(f"{path}: a corrupt evaluation ({error})") from None
    return data


def check_baseline(
    baseline: Mapping[str, Any],
    path: str | Path,
    *,
    task: tuple[str, int],
    suite: tuple[str, int],
    seat: str,
    partners: Sequence[str] | None = None,
) -> None:
    """ConfigError naming the difference unless ``baseline`` evaluated the same task (id, version), suite (name,
    version) and seat, with every partner in ``partners``: only then do its trials compare with ours.

    Args:
        baseline: a record, as ``load_evaluation`` reads it.
        path: where the baseline was read from, for the messages.
        task: this evaluation's task, ``(id, version)``.
        suite: this evaluation's suite, ``(name, version)``.
        seat: this evaluation's seat.
        partners: the partners this evaluation played (None: not checked).

    Raises:
        ConfigError: another task or suite (or version of one), another seat, or a partner the baseline did not
            play.
    """
    theirs = {
        "task": (baseline["task"].get("id"), baseline["task"].get("version")),
        "suite": (baseline["suite"].get("name"), baseline["suite"].get("version")),
    }
    for what, ours in (("task", task), ("suite", suite)):
        if tuple(theirs[what]) != tuple(ours):
            raise ConfigError(
                f"--against {path}: it evaluated {what} {theirs[what][0]} version {theirs[what][1]}, "
                f"this evaluation {what} {ours[0]} version {ours[1]}; compare evaluations of the same {what}"
            )
    if baseline["seat"] != seat:
        raise ConfigError(
            f"--against {path}: its agent sat in {baseline['seat']}, this one in {seat}; compare the same seat"
        )
    if partners is not None:
        played = [p["name"] for p in baseline["partners"]]
        lacking = [name for name in partners if name not in played]
        if lacking:
            raise ConfigError(f"--against {path}: it has no trials with {lacking}; it played {', '.join(played)}")


def compare(record: Mapping[str, Any], baseline: Mapping[str, Any], path: str | Path) -> dict[str, Any]:
    """The ``against`` block: the probability that this agent scores more than the baseline's, overall (the mean
    over this evaluation's partners) and per partner, each with its stratified-bootstrap 95% interval.

    Args:
        record: this evaluation's record (``evaluation_record``).
        baseline: the baseline's record (``load_evaluation``).
        path: where the baseline was read from, for the block and the messages.

    Returns:
        ``{"file", "agent", "probability_of_improvement", "ci95", "partners"}``: the baseline's file and agent
            spec, the overall probability of improvement and its interval, and each partner's under its name.

    Raises:
        ConfigError: a baseline that does not compare (``check_baseline``).
    """
    names = [p["name"] for p in record["partners"]]
    check_baseline(
        baseline, path, partners=names, seat=record["seat"],
        task=(record["task"]["id"], record["task"]["version"]),
        suite=(record["suite"]["name"], record["suite"]["version"]),
    )  # fmt: skip
    theirs = {p["name"]: p["scores"] for p in baseline["partners"]}
    ours = [p["scores"] for p in record["partners"]]
    point, interval = stats.probability_of_improvement(ours, [theirs[name] for name in names])
    each = {}
    for name, scores in zip(names, ours, strict=True):
        p, ci = stats.probability_of_improvement([scores], [theirs[name]])
        each[name] = {"probability_of_improvement": p, "ci95": _pair(ci)}
    return {
        "file": str(path),
        "agent": baseline["agent"].get("spec") if isinstance(baseline["agent"], dict) else baseline["agent"],
        "probability_of_improvement": point,
        "ci95": _pair(interval),
        "partners": each,
    }


def table_rows(record: Mapping[str, Any]) -> list[dict[str, Any]]:
    """One row per partner and an ``overall`` row: the columns of ``evaluation.csv``.

    Args:
        record: an evaluation's record (``evaluation_record``, or ``load_evaluation``'s).

    Returns:
        The rows, each a dict keyed by ``CSV_COLUMNS`` (and ``POI_COLUMNS`` where the record has ``against``).
    """
    against = record.get("against")
    rows = []
    for entry in [*record["partners"], {"name": "overall", "kind": "", "rung": "", **record["overall"]}]:
        row: dict[str, Any] = {
            "partner": entry["name"], "kind": entry["kind"], "rung": entry["rung"], "success": entry["success"],
            "mean_score": entry["mean_score"], "iqm": entry["iqm"], "ci95_low": entry["ci95"][0],
            "ci95_high": entry["ci95"][1], "n": entry["n"],
        }  # fmt: skip
        if against:
            poi = against if entry["name"] == "overall" else against["partners"][entry["name"]]
            row.update(poi=poi["probability_of_improvement"], poi_low=poi["ci95"][0], poi_high=poi["ci95"][1])
        rows.append(row)
    return rows


def format_table(record: Mapping[str, Any]) -> str:
    """The table ``coplay evaluate`` prints: a line per partner, by rung, then the overall line.

    Args:
        record: an evaluation's record (``evaluation_record``, or ``load_evaluation``'s).

    Returns:
        The table as text: a title line, the header, and a line per partner and overall (with the probability
            of improvement where the record has ``against``), without a final newline.
    """
    against = record.get("against")
    header = ["partner", "kind", "rung", "success", "mean score [95% CI]", "IQM", "n"]
    if against:
        header.append(f"P(better than {against['agent']}) [95% CI]")
    lines = []
    for row in table_rows(record):
        cells = [
            str(row["partner"]), str(row["kind"]), str(row["rung"]), f"{row['success']:.0%}",
            f"{row['mean_score']:.1f} [{row['ci95_low']:.1f}, {row['ci95_high']:.1f}]", f"{row['iqm']:.1f}",
            str(row["n"]),
        ]  # fmt: skip
        if against:
            cells.append(f"{row['poi']:.2f} [{row['poi_low']:.2f}, {row['poi_high']:.2f}]")
        lines.append(cells)
    widths = [max(len(c) for c in column) for column in zip(header, *lines, strict=True)]

    def line(cells: Sequence[str]) -> str:
        padded = (c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths, strict=True)))
        return "  ".join(padded)

    rule = "  ".join("-" * w for w in widths)
    body = [line(cells) for cells in lines]
    title = (
        f"{record['agent']['spec']} in {record['seat']}, {record['task']['id']}, suite {record['suite']['name']} "
        f"v{record['suite']['version']}, {record['trials']} trials per partner"
    )
    return "\n".join([title, line(header), rule, *body[:-1], rule, body[-1]])


def _csv_bytes(record: Mapping[str, Any]) -> bytes:
    buffer = io.StringIO()
    columns = CSV_COLUMNS + (POI_COLUMNS if record.get("against") else ())
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(table_rows(record))
    return buffer.getvalue().encode()


def _figure_bytes(record: Mapping[str, Any], baseline: Mapping[str, Any] | None) -> bytes:
    """Mean score and its 95% interval per partner (by rung), then overall; the baseline's beside it."""
    entries = [*record["partners"], {"name": "overall", "rung": None, **record["overall"]}]
    series = [(record["agent"]["spec"], entries, "tab:blue")]
    if baseline is not None:
        theirs = {p["name"]: p for p in baseline["partners"]}
        matched = [theirs.get(e["name"]) for e in entries[:-1]]
        if all(m is not None for m in matched):
            overall = {"name": "overall", **baseline["overall"]}
            if len(matched) != len(baseline["partners"]):  # we played a subset: their overall over that subset
                overall = {"name": "overall", **_overall([m for m in matched if m is not None])}
            series.append((f"{baseline['agent']['spec']} (baseline)", [*matched, overall], "tab:gray"))
    plt = pyplot()
    with FIGURE_LOCK:
        fig, axis = plt.subplots(figsize=(2.0 + 0.75 * len(entries), 4.0), dpi=110)
        width = 0.36 if len(series) > 1 else 0.0
        for i, (label, points, colour) in enumerate(series):
            xs = np.arange(len(points)) + (i - (len(series) - 1) / 2) * width
            means = np.array([p["mean_score"] for p in points])
            low = means - np.array([p["ci95"][0] for p in points])
            high = np.array([p["ci95"][1] for p in points]) - means
            axis.errorbar(xs, means, yerr=[low, high], fmt="o", capsize=4, color=colour, label=label)
        ticks = [e["name"] if e["rung"] is None else f"{e['name']}\nrung {e['rung']}" for e in entries]
        axis.set_xticks(range(len(entries)), ticks, rotation=45, ha="right", fontsize=8)
        axis.axvline(len(entries) - 1.5, color="#bbb", linewidth=0.8)
        top = max(200.0, *(p["ci95"][1] for _, points, _ in series for p in points))
        axis.set_ylim(-5, top + 5)
        axis.set_ylabel("mean score, 95% CI")
        where = f"{record['task']['id']}, suite {record['suite']['name']}, agent in {record['seat']}"
        axis.set_title(where, fontsize=9)
        axis.legend(fontsize=8, loc="best")
        fig.tight_layout()
        buffer = io.BytesIO()
        fig.savefig(buffer, format="png")
        plt.close(fig)
    return buffer.getvalue()


def write_evaluation(
    evaluation: Evaluation, out: str | Path, *, against: str | Path | None = None
) -> tuple[dict[str, Any], dict[str, Path]]:
    """Write ``evaluation`` to ``out``: its record (with the comparison ``against`` a baseline's
    ``evaluation.json``, where given), the CSV table and the figure; return the record and the paths.

    Each file is written atomically, ``evaluation.json`` last.

    Args:
        evaluation: what ``evaluate`` returned.
        out: the folder to write to (made if missing); files already there of the same names are replaced.
        against: a baseline's ``evaluation.json`` (or its folder) to compare with (None: no comparison).

    Returns:
        ``(record, paths)``: the record written to ``evaluation.json``, and the paths written under ``"csv"``,
            ``"figure"`` and ``"json"``.

    Raises:
        ConfigError: an evaluation that played no partner, or a baseline that does not compare.
        FileError: a baseline that cannot be read (``load_evaluation``).
    """
    record = evaluation_record(evaluation)
    baseline = None
    if against is not None:
        baseline = load_evaluation(against)
        record["against"] = compare(record, baseline, against)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = {"csv": out / CSV_NAME, "figure": out / FIGURE_NAME, "json": out / JSON_NAME}
    write_atomic(written["csv"], _csv_bytes(record))
    write_atomic(written["figure"], _figure_bytes(record, baseline))
    text = json.dumps(record, indent=1, allow_nan=False)
    write_atomic(written["json"], (text + "\n").encode())
    return record, written
