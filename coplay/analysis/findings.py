"""The paper's findings, checked in one study folder (``coplay study`` output), and tabled over several.

Each finding is one of the paper's qualitative claims (SPEC "The experiments", docs/study.md) turned into a rule
that a study's files either satisfy or not, with the figures the rule was judged on. A finding with nothing to
judge (no weak participant to ask why, a part the config left out) is ``None``, not a pass. Over several studies
(seeds) a finding counts as reproduced only where it holds in every one.

The thresholds are written here, once, before the studies they judge were run: a test passes at 80% (SPEC);
"half" of the pilot group is three to seven of ten; a rise is 20 points from the first block to the last; a
plateau is the last three blocks within 15 points; a weak participant ends with their own agent at 50% or less.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from coplay.analysis.curves import agent_vs_expert, colearning_curve, fit, read_trials, relation
from coplay.analysis.study_config import TRAINING_PARTS
from coplay.core.errors import ConfigError, FileError
from coplay.core.files import read_text

PASS = 0.8  # a test passes at 8 of 10 (SPEC)
RISE = 0.2  # co-learning success, last block minus first
PLATEAU = 0.15  # the last three blocks' spread
WEAK = 0.5  # own agent, last: success at or below this
HALF = (3, 7)  # of the pilot group's ten, "about half"
_ROUNDING = 1e-9  # rates are means of counts: 1.0 - 0.8 is 0.19999999999999996, which is a 20-point rise


def _at_least(rate: float, threshold: float) -> bool:
    return bool(rate >= threshold - _ROUNDING)


def _at_most(rate: float, threshold: float) -> bool:
    return bool(rate <= threshold + _ROUNDING)


@dataclass(frozen=True)
class Finding:
    key: str
    claim: str  # what the paper says
    measured: str  # the figures it was judged on
    holds: bool | None  # None: nothing to judge here


@dataclass(frozen=True)
class Study:
    """What a finding reads from one study folder; any part may be missing (None or empty)."""

    name: str
    histories: dict[str, list[dict[str, Any]]]  # agent name -> trials.csv rows
    parts: dict[str, str]  # agent name -> the study part it came from (pilot, pilot_group, ...)
    crossplay: pd.DataFrame | None
    correlation: pd.DataFrame | None

    @classmethod
    def load(cls, folder: str | Path) -> Study:
        folder = Path(folder)
        text = read_text(folder / "study.json", "study file", json.loads, corrupt=(json.JSONDecodeError,),
                         problem="not valid JSON")  # fmt: skip
        agents = text.get("agents") if isinstance(text, dict) else None
        if not isinstance(agents, dict):
            raise FileError(f"{folder / 'study.json'}: no 'agents' table (is this a coplay study folder?)")
        part_of = {top: part for part, (_, top) in TRAINING_PARTS.items()}
        histories, parts = {}, {}
        for agent, run in agents.items():
            trials = folder / run["folder"] / "trials.csv"
            if trials.exists():
                histories[agent], parts[agent] = read_trials(trials), part_of[run["folder"].split("/")[0]]
        crossplay = folder / "crossplay" / "trials.csv"
        correlation = folder / "testdrive" / "correlation.csv"
        return cls(
            name=folder.name,
            histories=histories,
            parts=parts,
            crossplay=pd.read_csv(crossplay) if crossplay.exists() else None,
            correlation=pd.read_csv(correlation, index_col=0) if correlation.exists() else None,
        )

    def of(self, part: str) -> dict[str, list[dict[str, Any]]]:
        return {a: h for a, h in self.histories.items() if self.parts[a] == part}

    def own_agents(self) -> dict[str, str]:
        """Each cross-play participant's own agent (the participant's name is its agent's)."""
        if self.crossplay is None or "role" not in self.crossplay:
            return {}
        own = self.crossplay[self.crossplay["role"].astype(str).str.startswith("own")]
        return {p: p for p in dict.fromkeys(own["partner"])}


def _last_test_success(history: Sequence[dict[str, Any]]) -> float | None:
    tests = pd.DataFrame([r for r in history if r["kind"] == "test" and r.get("agent", "learner") == "learner"])
    if tests.empty:
        return None
    return float(tests[tests["step"] == tests["step"].max()]["success"].astype(bool).mean())


def _percent(values: Sequence[float]) -> str:
    return ", ".join(f"{100 * v:.0f}%" for v in values)


def pilot_learns(study: Study) -> Finding:
    claim = "The pilot's agent learns to play with the expert (its last test at 80% or more)."
    pilots = study.of("pilot")
    if not pilots:
        return Finding("pilot_learns", claim, "no pilot run", None)
    success = _last_test_success(next(iter(pilots.values())))
    if success is None:
        return Finding("pilot_learns", claim, "the pilot has no test", None)
    return Finding("pilot_learns", claim, f"last test {100 * success:.0f}%", _at_least(success, PASS))


def pretrained_plays(study: Study) -> Finding:
    claim = "The pre-trained agent passes its test (80% or more), so co-learning starts from an agent that plays."
    runs = study.of("pretrained")
    success = _last_test_success(next(iter(runs.values()))) if runs else None
    if success is None:
        return Finding("pretrained_plays", claim, "no pre-training test", None)
    return Finding("pretrained_plays", claim, f"test {100 * success:.0f}%", _at_least(success, PASS))


def pilot_group_half_worse(study: Study) -> Finding:
    claim = "About half of the pilot group play worse with their agent than with the expert in its seat (5 of 10)."
    table = agent_vs_expert(study.of("pilot_group"))
    if table.empty or table["with"].nunique() < 2:
        return Finding("pilot_group_half_worse", claim, "no pilot group with both tests", None)
    scores = table.pivot_table(index="participant", columns="with", values="mean_score")
    scores = scores.reindex(list(dict.fromkeys(table["participant"])))  # the study's order: S1, S2, ..., S10
    other = next(c for c in scores.columns if c != "learner")
    worse = list(scores.index[scores["learner"] < scores[other]])
    measured = f"{len(worse)} of {len(scores)} worse with their agent ({', '.join(worse) or 'none'})"
    return Finding("pilot_group_half_worse", claim, measured, HALF[0] <= len(worse) <= HALF[1])


def _blocks(study: Study) -> pd.DataFrame | None:
    co = study.of("co_learning")
    return colearning_curve(co) if len(co) >= 2 else None


def colearning_rises(study: Study) -> Finding:
    claim = "Co-learning success rises over the 80 trials (last block 20 points or more above the first)."
    curve = _blocks(study)
    if curve is None or len(curve) < 2:
        return Finding("colearning_rises", claim, "fewer than two co-learning runs or blocks", None)
    success = curve["mean_success"].tolist()
    return Finding("colearning_rises", claim, _percent(success), _at_least(success[-1] - success[0], RISE))


def colearning_plateaus(study: Study) -> Finding:
    claim = "A plateau begins towards the end of co-learning (the last three blocks within 15 points)."
    curve = _blocks(study)
    if curve is None or len(curve) < 3:
        return Finding("colearning_plateaus", claim, "fewer than three co-learning blocks", None)
    last = curve["mean_success"].tolist()[-3:]
    spread = float(np.ptp(last))
    return Finding("colearning_plateaus", claim, f"last three blocks {_percent(last)}", _at_most(spread, PLATEAU))


def _own_last(study: Study) -> pd.DataFrame | None:
    """Per cross-play participant: success and mean score with their own agent last, and mean score with others."""
    rows = study.crossplay
    if rows is None or "role" not in rows or not (rows["role"] == "own-last").any():
        return None
    last = rows[rows["role"] == "own-last"].groupby("partner", sort=False)
    others = rows[~rows["role"].astype(str).str.startswith("own")].groupby("partner", sort=False)["score"].mean()
    table = pd.DataFrame({"success": last["success"].mean(), "own_score": last["score"].mean()})
    return table.assign(others_score=others.reindex(table.index))


def participants_divide(study: Study) -> Finding:
    claim = "A divide between participants: some do well with their own agent, some badly (paper: 3 well, 2 badly)."
    table = _own_last(study)
    if table is None:
        return Finding("participants_divide", claim, "no cross-play with own agents", None)
    weak = [p for p, rate in table["success"].items() if _at_most(rate, WEAK)]
    strong = [p for p, rate in table["success"].items() if _at_least(rate, PASS)]
    measured = f"own agent, last: {len(strong)} at 80% or more, weak (50% or less): {', '.join(weak) or 'none'}"
    return Finding("participants_divide", claim, measured, bool(weak) and bool(strong))


def weak_helped_by_others(study: Study) -> Finding:
    claim = "The weak participants' problem is their agent: other agents improve their game."
    table = _own_last(study)
    weak = table[table["success"] <= WEAK + _ROUNDING] if table is not None else None
    if weak is None or weak.empty:
        return Finding("weak_helped_by_others", claim, "no weak participant", None)
    helped = weak["others_score"] > weak["own_score"]
    measured = "; ".join(f"{p}: own {r.own_score:.1f}, others {r.others_score:.1f}" for p, r in weak.iterrows())
    return Finding("weak_helped_by_others", claim, measured, bool(helped.all()))


def _test_agents(study: Study) -> pd.Series | None:
    """Each cross-play test agent's mean over participants of their mean score with it."""
    rows = study.crossplay
    if rows is None:
        return None
    others = rows[~rows["role"].astype(str).str.startswith("own")] if "role" in rows else rows
    return others.groupby(["agent", "partner"])["score"].mean().groupby("agent").mean()


def expert_agent_best(study: Study) -> Finding:
    claim = "Of the test agents, the expert's agent gets the best play from the participants."
    means = _test_agents(study)
    if means is None or "expert" not in means or len(means) < 2:
        return Finding("expert_agent_best", claim, "no cross-play with the expert's agent and another", None)
    order = means.sort_values(ascending=False)
    measured = ", ".join(f"{a} {s:.1f}" for a, s in order.items())
    return Finding("expert_agent_best", claim, measured, order.index[0] == "expert")


def s7_above_s1_s5(study: Study) -> Finding:
    claim = "After the expert's agent, S7's gets the best play; S1's and S5's less."
    means = _test_agents(study)
    if means is None or not {"S1", "S5", "S7"} <= set(means.index):
        return Finding("s7_above_s1_s5", claim, "no cross-play with S1, S5 and S7", None)
    measured = f"S7 {means['S7']:.1f}, S1 {means['S1']:.1f}, S5 {means['S5']:.1f}"
    return Finding("s7_above_s1_s5", claim, measured, bool(means["S7"] > max(means["S1"], means["S5"])))


def own_agent_best(study: Study) -> Finding:
    claim = "The participants do well with their own agents: most score more with it (last) than with the others."
    table = _own_last(study)
    if table is None:
        return Finding("own_agent_best", claim, "no cross-play with own agents", None)
    better = list(table.index[table["own_score"] > table["others_score"]])
    measured = f"{len(better)} of {len(table)} ({', '.join(better) or 'none'})"
    return Finding("own_agent_best", claim, measured, len(better) > len(table) / 2)


def score_follows_correlation(study: Study) -> Finding:
    claim = "The higher a test agent's correlation with the participant's own agent, the better they play with it."
    own = study.own_agents()
    if study.crossplay is None or study.correlation is None or not own:
        return Finding("score_follows_correlation", claim, "no cross-play with own agents and test-drive", None)
    try:
        slope, _, r = fit(relation(study.crossplay, study.correlation, own))
    except ConfigError as error:
        return Finding("score_follows_correlation", claim, str(error), None)
    return Finding("score_follows_correlation", claim, f"slope {slope:+.1f}, r = {r:.2f}", slope > 0)


FINDINGS: tuple[Callable[[Study], Finding], ...] = (
    pilot_learns,
    pilot_group_half_worse,
    pretrained_plays,
    colearning_rises,
    colearning_plateaus,
    participants_divide,
    weak_helped_by_others,
    expert_agent_best,
    s7_above_s1_s5,
    own_agent_best,
    score_follows_correlation,
)


def study_findings(folder: str | Path) -> list[Finding]:
    """Every finding in one study folder."""
    study = Study.load(folder)
    return [finding(study) for finding in FINDINGS]


def _mark(holds: bool | None) -> str:
    return {True: "holds", False: "does not hold", None: "-"}[holds]


def reproduced(cells: Sequence[Finding]) -> bool | None:
    """Holds in every study; None where no study could judge it, False where any judged it false or could not."""
    judged = [c.holds for c in cells]
    if all(h is None for h in judged):
        return None
    return all(h is True for h in judged)


def findings_table(folders: Sequence[str | Path]) -> tuple[str, list[dict[str, Any]]]:
    """A Markdown table (a finding per row, a study per column, and whether it holds in all) and its data."""
    names = [Path(f).name for f in folders]
    if len(set(names)) != len(names):
        raise ConfigError(f"study folders need different names to be told apart: {names}")
    per_study = [study_findings(f) for f in folders]
    rows, lines = [], []
    lines.append("| the paper says | " + " | ".join(names) + " | reproduced in all |")
    lines.append("| --- |" + " --- |" * (len(names) + 1))
    for cells in zip(*per_study, strict=True):
        all_hold = reproduced(cells)
        shown = [f"{_mark(c.holds)}: {c.measured}" for c in cells]
        lines.append(f"| {cells[0].claim} | " + " | ".join(shown) + f" | **{_mark(all_hold)}** |")
        rows.append({"key": cells[0].key, "claim": cells[0].claim, "reproduced": all_hold,
                     "studies": {n: asdict(c) for n, c in zip(names, cells, strict=True)}})  # fmt: skip
    return "\n".join(lines) + "\n", rows
