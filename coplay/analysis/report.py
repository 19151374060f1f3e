"""``coplay report DIR``: one self-contained HTML page of every table and figure found under DIR.

It recognises what coplay writes: training runs (``run.json`` with
``trials.csv`` and ``learning_curve.png``), test-drives (``grid.json``),
cross-plays (``settings.json``) and evaluations (``evaluation.json``). Each section is captioned with what was run.
With two or more co-learning runs it also draws the co-learning curve over
them; for a cross-play with own agents (``--own``) and a test-drive of them,
the score against the correlation with the own agent. Figures are embedded
as base64 PNG, so the page needs nothing else.
"""

from __future__ import annotations

import base64
import html
import io
import json
import platform
import re
import tempfile
from pathlib import Path
from typing import Any

import pandas as pd

from coplay.analysis.curves import (
    agent_vs_expert,
    colearning_curve,
    fit,
    plot_agent_vs_expert,
    plot_colearning_curve,
    plot_relation,
    read_trials,
    relation,
)
from coplay.core.errors import ConfigError, FileError
from coplay.core.files import read_file, read_text
from coplay.core.version import __version__

# What the report reads from each JSON file coplay writes.
RUN_KEYS = ("protocol", "protocol_source", "seed", "seats", "steps_done", "steps", "coplay_version")
GRID_KEYS = ("states", "axes", "agents")
SETTINGS_KEYS = ("seat", "trials", "order", "seed", "swap", "orders")
STUDY_KEYS = ("config_source", "coplay_version", "config_text", "agents")


def _json(path: Path, what: str, keys: tuple[str, ...]) -> dict[str, Any]:
    """A JSON file coplay wrote, with ``keys``; FileError naming the file otherwise."""
    data = read_text(path, what, json.loads, corrupt=(json.JSONDecodeError,), problem="not valid JSON")
    missing = [key for key in keys if key not in data] if isinstance(data, dict) else list(keys)
    if missing:
        raise FileError(f"{path}: not a coplay {what} (it lacks {missing})")
    return data


def _csv(path: Path, **options: Any) -> pd.DataFrame:
    """A CSV table coplay wrote; FileError naming the file if it cannot be read."""
    return read_file(path, "CSV table", lambda data: pd.read_csv(io.BytesIO(data), **options),
                     corrupt=(ValueError,), problem="not a readable CSV table")  # fmt: skip


def _image(path: Path, alt: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode()
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _caption(text: str) -> str:
    return f'<p class="caption">{html.escape(text)}</p>'


def _table(frame: pd.DataFrame, *, index: bool = False) -> str:
    table = frame.to_html(float_format=lambda v: f"{v:.3f}", border=0, classes="table", index=index, na_rep="")
    return f'<div class="wide">{table}</div>'  # a 20-agent matrix scrolls instead of running off the page


def _natural(path: Path) -> list[Any]:
    """A sort key that puts S2 before S10."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", str(path))]


def _study_section(study: dict[str, Any]) -> list[str]:
    """What ``coplay study`` ran: its config, its agents and the wall time of each part."""
    agents = pd.DataFrame([{"agent": name, **facts} for name, facts in study["agents"].items()])
    agents["protocol"] = [Path(p).stem for p in agents["protocol"]]
    for name, facts in study.get("runs", {}).items():
        agents.loc[agents["agent"] == name, "seconds"] = f"{facts['seconds']:.0f}"
    seconds = ", ".join(f"{part} {value:.0f} s" for part, value in study.get("seconds", {}).items())
    return [
        "<h2>The study</h2>",
        _caption(
            f"config {study['config_source']}, coplay {study['coplay_version']}, {_workers(study)}; "
            f"wall time: {seconds or 'not finished'}"
        ),
        _table(agents),
        f"<details><summary>config</summary><pre>{html.escape(study['config_text'])}</pre></details>",
    ]


def _findings_section(root: Path) -> list[str]:
    """The paper's findings, each judged on this study's files (coplay.analysis.findings)."""
    from coplay.analysis.findings import study_findings

    marks = {True: "holds", False: "does not hold", None: "nothing to judge"}
    rows = [{"the paper says": f.claim, "here": marks[f.holds], "measured": f.measured} for f in study_findings(root)]
    return [
        "<h2>The paper's findings in this study</h2>",
        _table(pd.DataFrame(rows)),
        _caption("one study seed: a finding is reproduced only where it holds over seeds (docs/study.md)"),
    ]


def _runs(root: Path) -> list[tuple[Path, dict[str, Any]]]:
    found = {p.parent for p in root.rglob("run.json")} | {p.parent for p in root.rglob("run.pt")}
    folders = sorted(found, key=_natural)
    return [(folder, _about(folder)) for folder in folders if (folder / "trials.csv").exists()]


def _about(folder: Path) -> dict[str, Any]:
    """A run's ``run.json``; for a run written before there was one, the same facts from ``run.pt``."""
    if (folder / "run.json").exists():
        return _json(folder / "run.json", "run summary", RUN_KEYS)
    from trainers.checkpoint import read_torch_file
    from trainers.protocol import parse_protocol, parse_toml

    path = folder / "run.pt"
    data = read_torch_file(path, "run checkpoint")
    needed = ("protocol_text", "protocol_source", "learners", "partners", "seed", "position", "coplay_version")
    missing = [key for key in needed if key not in data] if isinstance(data, dict) else list(needed)
    if missing:
        raise FileError(f"{path}: not a coplay run checkpoint (it lacks {missing})")
    protocol = parse_protocol(parse_toml(data["protocol_text"], str(path)), data["protocol_source"])
    seats = {**{s: "learner" for s in data["learners"]}, **data["partners"]}
    return {
        "protocol": protocol.name,
        "protocol_source": data["protocol_source"],
        "seed": data["seed"],
        "seats": dict(sorted(seats.items())),
        "steps_done": data["position"],
        "steps": len(protocol.schedule()),
        "coplay_version": data["coplay_version"],
    }


def _training_section(runs: list[tuple[Path, dict[str, Any]]], root: Path, heading: str) -> list[str]:
    if not runs:
        return []
    parts = [f"<h2>{html.escape(heading)}</h2>"]
    for folder, about in runs:
        seats = ", ".join(f"{s}: {who}" for s, who in about["seats"].items())
        parts.append(f"<h3>{html.escape(str(folder.relative_to(root)))}</h3>")
        if (folder / "learning_curve.png").exists():
            parts.append(_image(folder / "learning_curve.png", f"learning curve of {folder.name}"))
        learners = sorted({str(sac.get("learner", "paper")) for sac in about.get("sac", {}).values()})
        learner = f"learner {', '.join(learners)}, " if learners else ""
        parts.append(
            _caption(
                f"protocol {about['protocol']} ({about['protocol_source']}), seed {about['seed']}, {seats}; "
                f"{learner}{about['steps_done']} of {about['steps']} steps done; coplay {about['coplay_version']}"
            )
        )
        parts.extend(_learner_part(folder, about))
    return parts


def _learner_part(folder: Path, about: dict[str, Any]) -> list[str]:
    """What the learner did (learner.png, from trainers.diagnostics) and the signatures of collapse it showed."""
    parts = []
    if (folder / "learner.png").exists():
        parts.append(_image(folder / "learner.png", f"the learner's diagnostics in {folder.name}"))
    warnings = [(seat, w) for seat, said in about.get("warnings", {}).items() for w in said]
    if warnings:
        items = "".join(f"<li>{html.escape(seat)}: {html.escape(str(w['text']))}</li>" for seat, w in warnings)
        parts.append(f'<p class="warning">Signatures of collapse:</p><ul class="warning">{items}</ul>')
    elif (folder / "learner.png").exists():
        parts.append(_caption("no signature of collapse (diverging values, a saturated actor, a test that fell)"))
    return parts


def _histories(runs: list[tuple[Path, dict[str, Any]]], protocol: str) -> dict[str, list[dict[str, Any]]]:
    """The trial histories of the runs of ``protocol``, by folder name."""
    return {f.name: read_trials(f / "trials.csv") for f, a in runs if a["protocol"] == protocol}


def _colearning_section(runs: list[tuple[Path, dict[str, Any]]], scratch: Path) -> list[str]:
    co = _histories(runs, "co-learning")
    if len(co) < 2:
        return []
    curve = colearning_curve(co)
    path = plot_colearning_curve(curve, scratch / "colearning.png")
    return [
        "<h2>Co-learning over participants</h2>",
        _image(path, "co-learning curve"),
        _table(curve),
        _caption(f"success per 10-trial block, mean and SEM over the co-learning runs {list(co)}"),
    ]


def _pilot_group_section(runs: list[tuple[Path, dict[str, Any]]], scratch: Path) -> list[str]:
    group = _histories(runs, "pilot-group")
    table = agent_vs_expert(group)
    if table.empty or table["with"].nunique() < 2:
        return []
    path = plot_agent_vs_expert(table, scratch / "agent_vs_expert.png")
    return [
        "<h2>Pilot group: with the agent, and with the expert in its seat</h2>",
        _image(path, "score with the agent against with the expert"),
        _table(table),
        _caption(f"the last test of each kind in the pilot-group runs {list(group)}"),
    ]


def _testdrive_section(folder: Path, root: Path) -> list[str]:
    meta = _json(folder / "grid.json", "test-drive grid", GRID_KEYS)
    parts = [f"<h2>Test-drive: {html.escape(str(folder.relative_to(root)))}</h2>"]
    for name in ("correlation.png", "spatial_correlation.png"):
        if (folder / name).exists():
            parts.append(_image(folder / name, name))
    parts.append(_table(_csv(folder / "correlation.csv", index_col=0), index=True))
    axes = "; ".join(f"{a['name']} {a['low']}..{a['high']} step {a['step']}" for a in meta["axes"])
    agents = ", ".join(f"{n} = {p}" for n, p in meta["agents"].items())
    parts.append(_caption(f"{meta['states']:,} states ({axes}); agents: {agents}"))
    return parts


def _crossplay_section(folder: Path, root: Path, drives: list[Path], scratch: Path) -> list[str]:
    settings = _json(folder / "settings.json", "cross-play settings", SETTINGS_KEYS)
    parts = [f"<h2>Cross-play: {html.escape(str(folder.relative_to(root)))}</h2>"]
    for name in ("heatmap.png", "boxplot.png"):
        if (folder / name).exists():
            parts.append(_image(folder / name, name))
    parts.append(_table(_csv(folder / "summary.csv")))
    own = settings.get("own") or {}
    order = "own agent first and last, the others " if own else ""
    parts.append(
        _caption(
            f"agents in {settings['seat']}, {settings['trials']} trials a pairing, order {order}{settings['order']}, "
            f"seed {settings['seed']}, seats swapped too: {settings['swap']}; orders: {settings['orders']}"
        )
    )
    if (folder / "agents.csv").exists():
        parts.append("<h3>Each agent over partners</h3>")
        parts.append(_table(_csv(folder / "agents.csv")))
        parts.append(_caption("each partner's mean score with the agent; mean and SEM of those over the partners"))
    if own:
        parts += _relation_part(folder, own, drives, root, scratch)
    return parts


def _evaluation_section(folder: Path, root: Path) -> list[str]:
    """An evaluation by ``coplay evaluate``: its figure, its table, and the comparison with a baseline if made."""
    from coplay.benchmark.evaluation_output import FIGURE_NAME, load_evaluation, table_rows

    record = load_evaluation(folder)
    task, suite, boot = record["task"], record["suite"], record.get("bootstrap", {})
    parts = [f"<h2>Evaluation: {html.escape(str(folder.relative_to(root)))}</h2>"]
    if (folder / FIGURE_NAME).exists():
        parts.append(_image(folder / FIGURE_NAME, "mean score and its 95% interval per partner"))
    parts.append(_table(pd.DataFrame(table_rows(record))))
    parts.append(
        _caption(
            f"agent {record['agent']['spec']} in {record['seat']}; task {task['id']} (version {task['version']}), "
            f"suite {suite['name']} (version {suite['version']}, seed {suite.get('seed')}), {record['trials']} "
            f"trials per partner; coplay {record.get('coplay_version')}. ci95: percentile bootstrap of the mean "
            f"score ({boot.get('resamples', '?')} resamples), overall stratified by partner; iqm: the mean of "
            "the middle 50% of the trials"
        )
    )
    against = record.get("against")
    if against:
        low, high = against["ci95"]
        parts.append(
            _caption(
                f"probability of improvement over {against['agent']} ({against['file']}): "
                f"{against['probability_of_improvement']:.2f} [{low:.2f}, {high:.2f}], over all pairs of trials "
                "with each partner, averaged over partners (columns poi, poi_low, poi_high per partner)"
            )
        )
    return parts


def _relation_part(folder: Path, own: dict[str, str], drives: list[Path], root: Path, scratch: Path) -> list[str]:
    """Score against the test-drive correlation with the own agent, from the first test-drive that has them all."""
    for drive in drives:
        matrix = _csv(drive / "correlation.csv", index_col=0)
        if set(own.values()) <= set(matrix.index):
            break
    else:
        return [_caption("no test-drive here holds every own agent: the score-correlation relation is not drawn")]
    points = relation(_csv(folder / "trials.csv"), matrix, own)
    try:
        slope, _, r = fit(points)
    except ConfigError as error:
        return [_caption(f"score against correlation with the own agent not drawn: {error}")]
    path = plot_relation(points, scratch / f"relation-{len(list(scratch.iterdir()))}.png")
    return [
        "<h3>Score against correlation with the participant's own agent</h3>",
        _image(path, "cross-play score against test-drive correlation with the own agent"),
        _caption(
            f"{len(points)} (participant, agent) points, correlations from {drive.relative_to(root)}: "
            f"fitted slope {slope:.1f} score per unit correlation, Pearson r = {r:.2f}"
        ),
    ]


STYLE = """
body { font-family: sans-serif; max-width: 1100px; margin: 2em auto; color: #222; }
img { max-width: 100%; display: block; margin: 1em 0; }
.caption { color: #555; font-size: 0.9em; }
.wide { overflow-x: auto; }
table.table { border-collapse: collapse; font-size: 0.85em; margin: 0.5em 0; }
table.table td, table.table th { padding: 2px 8px; border-bottom: 1px solid #ddd; text-align: right; }
"""


def _online_section(root: Path, simulated: Path | None, scratch: Path) -> list[str]:
    """An online study (``coplay serve --study``'s folder), with its simulation (``coplay study-sim``) beside it."""
    from coplay.analysis.online_report import BOOTSTRAP, online_study, plot_online_curves
    from coplay.online.database import DATABASE_FILE

    def url(folder: Path) -> str:
        return f"sqlite:///{(folder / DATABASE_FILE).resolve()}"

    study = online_study(url(root), simulated=None if simulated is None else url(simulated))
    beside = f" beside its simulation ({simulated})" if simulated else " (no simulation given: --simulated DIR)"
    out = [f"<h2>Online study {html.escape(study.name)}: people and agents{html.escape(beside)}</h2>"]
    out += [_caption(note) for note in study.notes]
    shown = study.conditions.rename(columns={f"{v}_{end}": f"{v} 95% {end}" for v in ("score", "success")
                                             for end in ("low", "high")})  # fmt: skip
    out += ["<h3>Per condition, people as the unit</h3>", _table(shown),
            _caption(f"Each participant's mean over their trials, then the mean over participants; 95% bootstrap "
                     f"intervals over participants ({BOOTSTRAP} resamples).")]  # fmt: skip
    if len(study.curves):
        figure = plot_online_curves(study.curves, scratch / "online_curves.png")
        out += ["<h3>Learning curves</h3>", _image(figure, "score by trial, per condition and source"),
                _caption("Mean score over participants at each trial of the condition, with its 95% bootstrap "
                         "band; dashed: simulated people.")]  # fmt: skip
    if len(study.other_partners):
        out += ["<h3>Trials with another player in the partner's seat</h3>", _table(study.other_partners),
                _caption("A protocol's test with another player where the condition's partner sits (the "
                         "co-learning study's test with the expert): left out of the comparison above and of the "
                         "model.")]  # fmt: skip
    out += [f"<h3>Mixed-effects model: <code>{html.escape(study.model_formula)}</code></h3>"]
    out += [_table(study.model)] if study.model is not None else []
    out += [_caption(study.model_note)]
    if len(study.questionnaires):
        out += ["<h3>Questionnaires</h3>", _table(study.questionnaires)]
    if len(study.ended):
        out += ["<h3>Participants who did not complete</h3>", _table(study.ended)]
    return out


def build_report(root: str | Path, *, simulated: str | Path | None = None) -> str:
    """The HTML page for everything under ``root``; FileError if nothing coplay wrote is there, or a file of
    what is there cannot be read. An online study's folder is compared with its simulation's, ``simulated``."""
    from coplay.online.database import DATABASE_FILE

    root = Path(root)
    if not root.is_dir():
        raise FileError(f"{root}: no such folder" if not root.exists() else f"{root}: a file, not a folder")
    online = (root / DATABASE_FILE).is_file()
    if simulated is not None and not (Path(simulated) / DATABASE_FILE).is_file():
        raise FileError(f"--simulated {simulated}: no {DATABASE_FILE} there (coplay study-sim's --out)")
    runs = _runs(root)
    drives = sorted(p.parent for p in root.rglob("grid.json"))
    plays = sorted(p.parent for p in root.rglob("settings.json") if (p.parent / "summary.csv").exists())
    evaluations = sorted((p.parent for p in root.rglob("evaluation.json")), key=_natural)
    if not (runs or drives or plays or evaluations or online):
        raise FileError(
            f"{root}: no training run, test-drive or cross-play found, nor an evaluation or an online study "
            f"(run.json, grid.json, settings.json, evaluation.json, {DATABASE_FILE})"
        )
    import mujoco
    import torch

    versions = f"coplay {__version__}, torch {torch.__version__}, mujoco {mujoco.__version__}, "
    versions += f"Python {platform.python_version()}"
    body = [f"<h1>coplay report: {html.escape(root.name)}</h1>", _caption(f"{root.resolve()}; {versions}")]
    if (root / "study.json").exists():
        body += _study_section(_json(root / "study.json", "study file", STUDY_KEYS))
        body += _findings_section(root)
    pilots = [(folder, about) for folder, about in runs if about["protocol"] == "pilot"]
    with tempfile.TemporaryDirectory() as scratch:
        if online:
            body += _online_section(root, None if simulated is None else Path(simulated), Path(scratch))
        # The paper's figures first (SPEC item 7), in the order of its experiments; every other run last.
        body += _training_section(pilots, root, "The pilot: learning curve")
        body += _pilot_group_section(runs, Path(scratch))
        body += _colearning_section(runs, Path(scratch))
        for folder in evaluations:
            body += _evaluation_section(folder, root)
        for folder in plays:
            body += _crossplay_section(folder, root, drives, Path(scratch))
        for folder in drives:
            body += _testdrive_section(folder, root)
        body += _training_section([r for r in runs if r not in pilots], root, "Training runs")
    head = f"<meta charset='utf-8'><title>coplay report: {html.escape(root.name)}</title><style>{STYLE}</style>"
    return f"<!DOCTYPE html>\n<html><head>{head}</head><body>\n" + "\n".join(body) + "\n</body></html>\n"


def _workers(study: dict[str, Any]) -> str:
    """Where the training ran: "2 processes", or "Ray at local, 2 slots" for a study run with --ray."""
    if study.get("ray"):
        return f"Ray at {study['ray']}, {study.get('jobs')} slots"
    return f"{study.get('jobs')} processes"
