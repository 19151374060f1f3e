"""coplay report: one self-contained HTML page of the runs, test-drives and cross-plays in a folder."""

import json
import re

import torch

from coplay.cli import main
from trainers.checkpoint import save_checkpoint
from trainers.sac import SACTrainer

PROTOCOL = 'name = "co-learning"\n[[steps]]\nkind = "train"\ntrials = 2\nupdates_per_trial = 3\n'
GROUP = (
    'name = "pilot-group"\n[[steps]]\nkind = "train"\ntrials = 1\n[[steps]]\nkind = "test"\ntrials = 2\n'
    '[[steps]]\nkind = "test"\ntrials = 2\nagent = "scripted:expert"\n'
)


def test_report_embeds_every_result_with_its_caption(tmp_path, capsys):
    study = tmp_path / "study"
    (tmp_path / "co.toml").write_text(PROTOCOL)
    for persona in ("P1", "P2"):
        out = study / persona
        argv = ["train", "--protocol", str(tmp_path / "co.toml"), "--partner", f"scripted:{persona}", "--eager"]
        assert main([*argv, "--out", str(out), "--no-progress"]) == 0
    (tmp_path / "group.toml").write_text(GROUP)
    argv = ["train", "--protocol", str(tmp_path / "group.toml"), "--partner", "scripted:S3", "--eager", "--no-progress"]
    assert main([*argv, "--out", str(study / "S3")]) == 0
    torch.manual_seed(0)
    agent = save_checkpoint(tmp_path / "a.pt", SACTrainer(), full=False)
    assert main(["testdrive", f"a={agent}", f"b={study / 'P1' / 'agent-tilt_x.pt'}", "--out", str(study / "td")]) == 0
    argv = ["crossplay", "--agents", f"a=learned:{agent}", "--partners", "scripted:S1", "--trials", "2"]
    assert main([*argv, "--seed", "4", "--out", str(study / "cp")]) == 0
    capsys.readouterr()
    (study / "P2" / "run.json").unlink()  # a run from before run.json existed: its facts come from run.pt
    about = json.loads((study / "S3" / "run.json").read_text())
    about["warnings"] = {"tilt_x": [{"kind": "saturation", "updates": 9, "text": "the policy has saturated"}]}
    (study / "S3" / "run.json").write_text(json.dumps(about))

    assert main(["report", str(study), "-o", str(tmp_path / "report.html")]) == 0
    page = (tmp_path / "report.html").read_text()
    images = re.findall(r'src="data:image/png;base64,[A-Za-z0-9+/=]{1000,}"', page)
    # 3 learning curves and 3 learners' diagnostics, the pilot-group bars, the co-learning curve, the correlation
    # matrix (no --reference, so no spatial map), the cross-play heat map and box plot
    assert len(images) == 3 + 3 + 1 + 1 + 1 + 2
    assert "tilt_x: the policy has saturated" in page and "learner paper" in page
    assert not re.search(r'(src|href)="(http|file|/)', page), "nothing outside the page"
    captions = ("protocol co-learning", "tilt_y: scripted:P1", "tilt_y: scripted:P2", "1,265,625 states", "seed 4")
    for caption in (*captions, "Co-learning over", "with the expert in its seat"):
        assert caption in page, caption
    assert "<table" in page and "mean_score" in page

    assert main(["report", str(tmp_path / "empty"), "-o", str(tmp_path / "x.html")]) == 2
    (tmp_path / "nothing").mkdir()
    assert main(["report", str(tmp_path / "nothing"), "-o", str(tmp_path / "x.html")]) == 2
    assert "no training run, test-drive or cross-play found" in capsys.readouterr().err
