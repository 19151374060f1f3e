"""An online study's comparison: people next to agents, and the same study played by simulated people beside it.

``online_study(url, simulated=...)`` reads a study's database (``coplay serve --study``'s, and optionally a
``coplay study-sim`` of the same study file) and gives the report's sections, people as the unit throughout:

- per condition and source (``people``, ``simulated``), the participants who completed it, their mean score and
  success (each participant's mean over their trials), with 95% bootstrap intervals over participants; a
  condition's trials are those next to its partner, and a protocol's test with another player in that seat (the
  co-learning study's test with the expert) is summarised apart;
- learning curves: score by trial, the mean over participants with a 95% bootstrap band;
- questionnaires: each numeric item's mean, SD and n per condition and occasion, each choice item's counts;
- a mixed-effects model (statsmodels ``mixedlm``): score by condition and trial (and by source, with a
  simulation), with a random intercept per participant; its coefficients with 95% intervals.

Only completed participants enter the comparison; the others are counted by how they ended, with the reasons.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

BOOTSTRAP, CONFIDENCE, SEED = 2000, 0.95, 0  # resamples of participants, and the intervals' level


@dataclass
class OnlineStudy:
    """What the report shows of one online study (and its simulation)."""

    name: str
    conditions: pd.DataFrame  # condition, source, participants, score and success with their intervals
    curves: pd.DataFrame  # condition, source, trial, mean, low, high, participants
    questionnaires: pd.DataFrame  # questionnaire, occasion, item, condition, source, n, mean, sd (or counts)
    model: pd.DataFrame | None  # the mixed model's coefficients, or None when it could not be fit
    model_formula: str
    model_note: str  # how it was fit, or why it could not be
    ended: pd.DataFrame  # participants who did not complete: state, reason, count
    other_partners: pd.DataFrame  # condition, source, partner: trials with another player in the partner's seat
    notes: list[str] = field(default_factory=list)


def interval(values: np.ndarray, rng: np.random.Generator) -> tuple[float, float]:
    """The 95% percentile bootstrap interval of the mean of ``values`` (NaN for fewer than two)."""
    if len(values) < 2:
        return float("nan"), float("nan")
    means = rng.choice(values, size=(BOOTSTRAP, len(values)), replace=True).mean(axis=1)
    low, high = np.quantile(means, [(1 - CONFIDENCE) / 2, (1 + CONFIDENCE) / 2])
    return float(low), float(high)


def _tables(url: str, source: str) -> tuple[str, pd.DataFrame, pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    from coplay.online.export import read_tables

    studies, _, _, tables = read_tables(url)
    people, trials, answers = tables["participants"], tables["trials"], tables["answers"]
    for table in (people, trials, answers):
        table["source"] = source
    return studies[0].name, people, trials, answers, tables["events"]


def online_study(url: str, *, simulated: str | None = None) -> OnlineStudy:
    """The comparison of the study in the database at ``url``, with its simulation's at ``simulated``."""
    name, people, trials, answers, _ = _tables(url, "people")
    notes = []
    if simulated is not None:
        sim_name, sim_people, sim_trials, sim_answers, _ = _tables(simulated, "simulated")
        if sim_name != name:
            raise ValueError(f"the simulation is of study {sim_name!r}, not {name!r}")
        people = pd.concat([people, sim_people], ignore_index=True)
        trials = pd.concat([trials, sim_trials], ignore_index=True)
        answers = pd.concat([answers, sim_answers], ignore_index=True)
    completed = people[people["state"] == "completed"]
    ended = (people[people["state"] != "completed"].groupby(["source", "state", "reason"], dropna=False).size()
             .rename("participants").reset_index())  # fmt: skip
    played = trials[(trials["kind"] == "play") & trials["complete"]]
    played = played[played["participant"].isin(completed["participant"])]
    played = played.merge(completed[["participant", "condition"]].rename(columns={"condition": "assigned"}),
                          on="participant")  # fmt: skip
    # A condition is compared by the trials next to its partner (the player most of its trials had in the other
    # seat); a protocol's test with another player there (the co-learning study's expert) is shown apart.
    main = played.groupby("condition")["partner"].agg(lambda p: p.mode().iloc[0] if len(p) else "")
    with_main = played["partner"] == played["condition"].map(main)
    others = played[~with_main]
    played = played[with_main]
    rng = np.random.default_rng(SEED)
    rows = []
    for (condition, source), group in played.groupby(["condition", "source"]):
        each = group.groupby("participant").agg(score=("score", "mean"), success=("success", "mean"))
        row = {"condition": condition, "source": source, "participants": len(each), "trials": len(group)}
        for column in ("score", "success"):
            low, high = interval(each[column].to_numpy(float), rng)
            row.update({column: float(each[column].mean()), f"{column}_low": low, f"{column}_high": high})
        rows.append(row)
    conditions = pd.DataFrame(rows)
    apart = (others.groupby(["condition", "source", "partner"]).agg(participants=("participant", "nunique"),
             trials=("score", "size"), score=("score", "mean"), success=("success", "mean")).reset_index())  # fmt: skip
    curves = _curves(played, rng)
    model, formula, note = _model(played)
    if len(completed) < len(people):
        notes.append(f"{len(people) - len(completed)} participant(s) did not complete and are left out of the "
                     "comparison (counted below, with why)")  # fmt: skip
    flagged = completed[completed["flagged"]]
    if len(flagged):
        notes.append(f"{len(flagged)} completed participant(s) were marked by a screening rule and are included: "
                     + "; ".join(sorted(set(flagged["flags"]))))  # fmt: skip
    return OnlineStudy(name, conditions, curves, _questionnaires(answers, completed), model, formula, note, ended,
                       apart, notes)  # fmt: skip


def _curves(played: pd.DataFrame, rng: np.random.Generator) -> pd.DataFrame:
    """Per condition, source and trial number within the condition: the mean score over participants and its band."""
    played = played.copy()
    played["trial"] = played.groupby(["participant", "condition"])["number"].rank(method="first").astype(int)
    rows = []
    for (condition, source, trial), group in played.groupby(["condition", "source", "trial"]):
        scores = group["score"].to_numpy(float)
        low, high = interval(scores, rng)
        rows.append({"condition": condition, "source": source, "trial": int(trial), "mean": float(scores.mean()),
                     "low": low, "high": high, "participants": len(scores)})  # fmt: skip
    return pd.DataFrame(rows)


def _questionnaires(answers: pd.DataFrame, completed: pd.DataFrame) -> pd.DataFrame:
    mine = answers.merge(completed[["participant", "condition"]], on="participant")
    # An answer after a block belongs to that block's condition (within subjects, not the participant's order).
    after_block = mine["occasion"].str.contains(" block ", regex=False)
    mine.loc[after_block, "condition"] = mine.loc[after_block, "occasion"].str.split(" block ").str[0]
    rows = []
    for (questionnaire, occasion, item, condition, source), group in mine.groupby(
        ["questionnaire", "occasion", "item", "condition", "source"]
    ):
        values = [json.loads(v) for v in group["value"]]
        numbers = [float(v) for v in values if isinstance(v, int | float) and not isinstance(v, bool)]
        row = {"questionnaire": questionnaire, "occasion": occasion, "item": item, "condition": condition,
               "source": source, "n": len(values)}  # fmt: skip
        if numbers and len(numbers) == len([v for v in values if v is not None]):
            row.update({"mean": float(np.mean(numbers)), "sd": float(np.std(numbers, ddof=1)) if len(numbers) > 1
                        else float("nan"), "answers": ""})  # fmt: skip
        else:
            counted: dict[str, int] = {}
            for value in values:
                for one in value if isinstance(value, list) else [value]:
                    if isinstance(one, str) and len(one) <= 60:
                        counted[one] = counted.get(one, 0) + 1
            answered = ", ".join(f"{k}: {n}" for k, n in sorted(counted.items())) or "(free text)"
            row.update({"mean": float("nan"), "sd": float("nan"), "answers": answered})
        rows.append(row)
    return pd.DataFrame(rows)


def _model(played: pd.DataFrame) -> tuple[pd.DataFrame | None, str, str]:
    """Score by condition and trial (and source) with a random intercept per participant, by statsmodels."""
    import warnings

    import statsmodels.formula.api as smf

    terms = ["C(condition)"] if played["condition"].nunique() > 1 else []
    if played["source"].nunique() > 1:
        terms = [f"{terms[0]} * C(source)"] if terms else ["C(source)"]
    formula = "score ~ " + " + ".join([*terms, "trial"])
    data = played.rename(columns={"number": "trial"})[["score", "condition", "source", "trial", "participant"]]
    if data["participant"].nunique() < 3:
        return None, formula, "not fit: fewer than 3 participants"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            fitted = smf.mixedlm(formula, data, groups=data["participant"]).fit(reml=True)
        except (ValueError, np.linalg.LinAlgError) as error:
            return None, formula, f"not fit: {error}"
    low, high = fitted.conf_int().iloc[:, 0], fitted.conf_int().iloc[:, 1]
    table = pd.DataFrame({"coefficient": fitted.params, "low": low, "high": high, "p": fitted.pvalues})
    table = table.drop(index=[i for i in table.index if i == "Group Var"]).reset_index(names="term")
    said = sorted({str(w.message).split("\n")[0] for w in caught})
    note = (f"REML fit on {len(data)} trials of {data['participant'].nunique()} participants; random intercept "
            f"per participant (variance {float(fitted.cov_re.iloc[0, 0]):.3g})")  # fmt: skip
    return table, formula, note + ("; statsmodels warned: " + "; ".join(said) if said else "")


def plot_online_curves(curves: pd.DataFrame, path: Any) -> Any:
    """Score by trial per condition: people solid, simulated people dashed, each with its 95% band."""
    from coplay.analysis.curves import pyplot, save

    plt = pyplot()
    fig, axis = plt.subplots(figsize=(6.4, 3.8), dpi=110)
    colors: dict[str, Any] = {}
    for (condition, source), curve in curves.groupby(["condition", "source"]):
        color = colors.setdefault(condition, f"C{len(colors)}")
        style = "--" if source == "simulated" else "-"
        axis.plot(curve["trial"], curve["mean"], style, color=color, marker="o", ms=3,
                  label=f"{condition}, {source} (n = {int(curve['participants'].max())})")  # fmt: skip
        axis.fill_between(curve["trial"], curve["low"], curve["high"], color=color, alpha=0.15)
    axis.set_xlabel("trial of the condition")
    axis.set_ylabel("score (mean, 95% band)")
    axis.grid(alpha=0.3)
    axis.legend(fontsize=7)
    return save(fig, path)
