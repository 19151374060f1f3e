"""An online study's report: people as the unit, bootstrap intervals over them, the mixed-effects model recovering
a difference that was put in, and a simulation of the same study beside it."""

import numpy as np
import pytest

from coplay.analysis.online_report import online_study
from coplay.analysis.report import build_report
from coplay.core.errors import FileError
from coplay.online.database import StudyDatabase


def filled(folder, *, gap, participants=8, trials=6, seed=0, dropped=0):
    """A study database whose participants scored ``gap`` more in "b" than in "a", plus noise and a learning
    trend of 1 a trial; ``dropped`` more who left after a trial."""
    folder.mkdir(parents=True)
    url = f"sqlite:///{folder / 'study.sqlite'}"
    db = StudyDatabase(url, name="synthetic", sha256="a" * 64, conditions=["a", "b"])
    rng = np.random.default_rng(seed)
    for k in range(participants + dropped):
        row = db.arrive(f"P{k}")
        ability = rng.normal(0, 5)  # the random intercept
        for number in range(1 if k >= participants else trials):
            score = 20 + ability + number + (gap if row.condition == "b" else 0) + rng.normal(0, 2)
            db.store_trial(row.id, condition=row.condition, kind="play", number=number, recording="r",
                           recording_trial=number, score=round(score), success=score > 25, complete=True,
                           partner="sac:agent")  # fmt: skip
        if k < participants:  # and a test trial with another player in the partner's seat, 30 points higher
            db.store_trial(row.id, condition=row.condition, kind="play", number=trials, recording="r",
                           recording_trial=trials, score=90, success=True, complete=True,
                           partner="scripted:expert")  # fmt: skip
        if k >= participants:
            db.end(row.id, "left", "closed the page")
        else:
            db.store_answer(row.id, "partner", "end", "trust", int(rng.integers(1, 8)))
            db.complete(row.id, trials_wanted=trials + 1)
    return url


def test_the_model_recovers_the_difference_between_conditions_and_the_intervals_are_over_people(tmp_path):
    url = filled(tmp_path / "people", gap=10.0, dropped=2)
    study = online_study(url)
    model = study.model.set_index("term")
    gap = model.loc["C(condition)[T.b]"]
    assert gap["low"] < 10.0 < gap["high"] and 6 < gap["coefficient"] < 14
    trend = model.loc["trial"]
    assert trend["low"] < 1.0 < trend["high"]
    rows = study.conditions.set_index("condition")
    assert list(rows["participants"]) == [4, 4]  # the 2 who left are not in the comparison
    for _, row in rows.iterrows():
        assert row["score_low"] < row["score"] < row["score_high"]
    assert rows.loc["b", "score"] - rows.loc["a", "score"] > 5
    assert list(study.ended["reason"]) == ["closed the page"] and int(study.ended["participants"].iloc[0]) == 2
    trust = study.questionnaires[study.questionnaires["item"] == "trust"]
    assert sorted(trust["n"]) == [4, 4] and trust["mean"].between(1, 7).all()
    assert len(study.curves) == 2 * 6 and (study.curves["participants"] == 4).all()  # the expert's trial apart
    apart = study.other_partners.set_index("condition")
    assert list(apart["partner"]) == ["scripted:expert"] * 2 and (apart["score"] == 90).all()
    assert (apart["participants"] == 4).all()


def test_the_report_puts_the_simulation_beside_the_people_and_names_a_missing_one(tmp_path):
    filled(tmp_path / "people", gap=10.0)
    filled(tmp_path / "sim", gap=0.0, seed=1)
    page = build_report(tmp_path / "people", simulated=tmp_path / "sim")
    assert "people and agents beside its simulation" in page and "<img" in page
    assert "C(condition)[T.b]:C(source)[T.simulated]" in page  # the interaction: people's gap against the agents'
    study = online_study(f"sqlite:///{tmp_path / 'people' / 'study.sqlite'}",
                         simulated=f"sqlite:///{tmp_path / 'sim' / 'study.sqlite'}")  # fmt: skip
    interaction = study.model.set_index("term").loc["C(condition)[T.b]:C(source)[T.simulated]"]
    assert interaction["high"] < 0  # the simulated people show no gap: the difference is the people's
    with pytest.raises(FileError, match="no study.sqlite"):
        build_report(tmp_path / "people", simulated=tmp_path)
