"""Bad input through every subcommand, as a table: each case ends in exit status 2 and one or two lines that name
the argument or the file and the problem; no traceback, nothing printed of the work, and no advice to load a
file less safely.

Files: missing, empty, a folder, truncated, corrupt, text, and another format (a zip, a pickle of objects, a
torch file of something else, a TOML file of another kind). Numbers: negative, zero, NaN, infinite, huge.
Every case fails while the arguments are checked, so none trains, plays or reaches a network address.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch

from coplay.cli import SUBCOMMANDS, build_parser, main

# Phrases of torch's advice to weaken a safety setting; none may reach a user.
UNSAFE = ("weights_only", "safe_globals", "allowlist", "arbitrary code", "trust the source")

SESSION = (
    'participant = "P1"\nhuman_seat = "tilt_y"\nprotocol = "co-learning"\ncalibration = "lab.json"\n'
    '[robot]\nhost = "127.0.0.1"\n[mocap]\nserver = "127.0.0.1"\n[cue]\nkind = "none"\n'
)
STUDY = '[pilot]\nparticipant = "expert"\n'
CO_LEARNING_RUN = {"protocol": "co-learning", "protocol_source": "coplay:co-learning", "seed": 0, "seats": {},
                   "steps_done": 0, "steps": 1, "coplay_version": "0"}  # fmt: skip


def _files(root: Path) -> dict[str, Path]:
    """Every bad file and folder the table names, made once."""
    f: dict[str, Path] = {}

    def put(name: str, data: bytes | str) -> None:
        f[name] = root / name
        f[name].write_bytes(data.encode() if isinstance(data, str) else data)

    f["missing"] = root / "absent.pt"
    put("empty", b"")
    f["folder"] = root / "a-folder"
    f["folder"].mkdir()
    torch.save({"weights": torch.zeros(64)}, root / "whole.pt")
    whole = (root / "whole.pt").read_bytes()
    put("truncated", whole[: len(whole) // 2])
    put("corrupt", b"PK\x03\x04" + bytes(range(256)) * 4)  # a zip's first bytes, then garbage
    put("garbage", bytes(range(255, -1, -1)) * 4)
    put("text", "root:x:0:0:root:/root:/bin/bash\ndaemon:x:1:1:daemon:/usr/sbin:/usr/sbin/nologin\n")
    with zipfile.ZipFile(root / "foreign.zip", "w") as archive:
        archive.writestr("notes.txt", "not a torch file")
    f["zip"] = root / "foreign.zip"
    torch.save({"options": argparse.Namespace(x=1)}, root / "object.pt")  # loading it would run code
    f["object"] = root / "object.pt"
    torch.save([1, 2, 3], root / "list.pt")  # a torch file, but not coplay's
    f["torch"] = root / "list.pt"
    put("json", '{"name": "not toml"}')
    put("toml-protocol", 'name = "x"\n[[steps]]\nkind = "test"\ntrials = 1\n')  # a protocol, not a study
    put("toml-study", STUDY)  # a study, not a protocol or session
    put("toml-badsac", 'name = "x"\n[sac]\nlr = -1.0\n[[steps]]\nkind = "test"\ntrials = 1\n')
    put("toml-truncated", 'name = "x"\n[[steps]]\nkind = "te')
    put("session", SESSION)
    # Folders: a recording whose files are damaged, a run with a bad run.pt, results a report cannot read.
    from coplay.env import MazeEnv
    from coplay.play import run_trials
    from coplay.play.recording import Recorder
    from partners import Zero

    def recording(name: str) -> Path:
        env, seats = MazeEnv(), {"tilt_x": Zero(), "tilt_y": Zero()}
        run_trials(env, seats, 1, recorder=Recorder(root / name, config=env.config, partners=seats), seed=0)
        return root / name

    cut = recording("rec-truncated") / "trial_00000.parquet"
    cut.write_bytes(cut.read_bytes()[:300])
    f["rec-truncated"] = cut.parent
    (recording("rec-corrupt") / "manifest.json").write_bytes(bytes(range(256)))
    f["rec-corrupt"] = root / "rec-corrupt"
    (recording("rec-text") / "manifest.json").write_text("{ half a manifest")
    f["rec-text"] = root / "rec-text"
    (recording("rec-foreign") / "manifest.json").write_text(json.dumps({"format": "somebody-else"}))
    f["rec-foreign"] = root / "rec-foreign"
    pq.write_table(pa.table({"x": [1.0]}), recording("rec-parquet") / "trial_00000.parquet")
    f["rec-parquet"] = root / "rec-parquet"
    for name, data in (("run-truncated", whole[:100]), ("run-text", b"just text\n"), ("run-object", None)):
        (root / name).mkdir()
        if data is None:
            (root / name / "run.pt").write_bytes(f["object"].read_bytes())
        else:
            (root / name / "run.pt").write_bytes(data)
        f[name] = root / name
    for name, files in {
        "runs-corrupt-csv": {"trials.csv": bytes(range(256)), "run.json": json.dumps(CO_LEARNING_RUN)},
        "runs-foreign-csv": {"trials.csv": "x,y\n1,2\n"},
        "results-bad-grid": {"grid.json": "[1, 2"},
        "results-foreign-settings": {"settings.json": '{"colour": "red"}', "summary.csv": "a\n1\n"},
        "study-corrupt": {"study.json": "{ not json"},
    }.items():
        (root / name).mkdir()
        for file, data in files.items():
            (root / name / file).write_bytes(data.encode() if isinstance(data, str) else data)
        f[name] = root / name
    return f


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    return _files(tmp_path_factory.mktemp("bad"))


TORCH_FILES = ("missing", "empty", "folder", "truncated", "corrupt", "garbage", "text", "zip", "object", "torch")
TOML_FILES = ("missing", "empty", "folder", "garbage", "text", "json", "toml-truncated")
RECORDINGS = ("missing", "empty", "folder", "rec-truncated", "rec-corrupt", "rec-text", "rec-foreign", "rec-parquet")

# (case id, argv with {KIND} for a bad file's path, the kind); the message must name that path.
FILE_CASES: list[tuple[str, str]] = [
    *((f"play learned {k}", f"play --no-render --tilt-x learned:{{{k}}}") for k in TORCH_FILES),
    *((f"play proxy {k}", f"play --no-render --tilt-y proxy:{{{k}}}") for k in TORCH_FILES),
    *((f"play replay {k}", f"play --no-render --tilt-y replay:{{{k}}}") for k in RECORDINGS),
    *((f"play record {k}", f"play --no-render --record {{{k}}} --append") for k in ("empty", "text", "rec-corrupt")),
    ("play out is a file", "play --out {text}"),
    *((f"fit-proxy {k}", f"fit-proxy {{{k}}} --seat tilt_x -o {{missing}}.proxy") for k in RECORDINGS),
    ("fit-proxy output is a folder", "fit-proxy {rec-truncated} --seat tilt_x -o {folder}"),
    *((f"fit-sim {k}", f"fit-sim {{{k}}} -o {{missing}}.toml") for k in RECORDINGS),
    ("fit-sim output is a folder", "fit-sim {rec-truncated} -o {folder}"),
    ("fit-sim report is a file", "fit-sim {rec-truncated} -o {missing}.toml --report {text}"),
    *((f"testdrive {k}", f"testdrive x={{{k}}} --out {{missing}}.out") for k in TORCH_FILES),
    ("testdrive out is a file", "testdrive {truncated} --out {text}"),
    *(
        (f"crossplay agent {k}", f"crossplay --agents learned:{{{k}}} --partners zero --out {{missing}}.o")
        for k in TORCH_FILES
    ),  # fmt: skip
    *(
        (f"crossplay partner {k}", f"crossplay --agents zero --partners replay:{{{k}}} --out {{missing}}.o")
        for k in RECORDINGS
    ),  # fmt: skip
    ("crossplay out is a file", "crossplay --agents zero --partners zero --out {text}"),
    *((f"evaluate agent {k}", f"evaluate learned:{{{k}}} --seat tilt_x --out {{missing}}.e") for k in TORCH_FILES),
    *(
        (f"evaluate against {k}", f"evaluate zero --seat tilt_x --against {{{k}}} --out {{missing}}.e")
        for k in ("missing", "empty", "text", "folder")
    ),  # fmt: skip
    ("evaluate out is a file", "evaluate zero --seat tilt_x --out {text}"),
    ("tasks takes no argument", "tasks --nope"),
    *(
        (f"report {k}", f"report {{{k}}} -o {{missing}}.html")
        for k in (
            "missing",
            "empty",
            "folder",
            "text",
            "runs-corrupt-csv",
            "results-bad-grid",
            "results-foreign-settings",
        )
    ),  # fmt: skip
    ("report output is a folder", "report {runs-foreign-csv} -o {folder}"),
    *(
        (f"curves {k}", f"curves {{{k}}} --out {{missing}}.c")
        for k in ("missing", "empty", "folder", "text", "runs-corrupt-csv", "runs-foreign-csv", "rec-corrupt")
    ),
    ("curves out is a file", "curves {rec-truncated} --out {text}"),
    *((f"study config {k}", f"study --config {{{k}}} --out {{missing}}.s") for k in (*TOML_FILES, "toml-protocol")),
    ("study show-config folder", "study --show-config {folder}"),
    ("study out is a file", "study --config small --out {text}"),
    ("study out holds a corrupt study.json", "study --config small --out {study-corrupt}"),
    *(
        (f"train protocol {k}", f"train --protocol {{{k}}} --out {{missing}}.t")
        for k in (*TOML_FILES, "toml-study", "toml-badsac")
    ),  # fmt: skip
    *((f"train from {k}", f"train --protocol co-learning --from {{{k}}} --out {{missing}}.t") for k in TORCH_FILES),
    *(
        (f"train resume {k}", f"train --resume {{{k}}}")
        for k in ("missing", "text", "folder", "run-truncated", "run-text", "run-object")
    ),  # fmt: skip
    ("train out is a file", "train --protocol pilot --out {text}"),
    ("train show-protocol garbage", "train --show-protocol {garbage}"),
    *(
        (f"lab run session {k}", f"lab run --session {{{k}}} --out {{missing}}.l") for k in (*TOML_FILES, "toml-study")
    ),  # fmt: skip
    ("lab run out is a file", "lab run --session {session} --out {text}"),
    ("lab calibrate output is a folder", "lab calibrate --tray-body 1 --ball-body 2 -o {folder}"),
    *((f"serve from {k}", f"serve --protocol co-learning --from {{{k}}} --out {{missing}}.s") for k in TORCH_FILES),
    *((f"serve protocol {k}", f"serve --protocol {{{k}}} --out {{missing}}.s") for k in (*TOML_FILES, "toml-study")),
    *((f"serve partner {k}", f"serve --partner replay:{{{k}}} --out {{missing}}.s") for k in RECORDINGS),
    ("serve out is a file", "serve --out {text}"),
    ("study-data no database in a folder", "study-data {folder} --export {missing}.x"),
    *((f"study-sim {k}", f"study-sim {{{k}}} --out {{missing}}.sim") for k in TOML_FILES),
    *((f"serve study {k}", f"serve --study {{{k}}} --out {{missing}}.s") for k in TOML_FILES),
    *(
        (f"study-data database {k}", f"study-data {{folder}} --db sqlite:///{{{k}}} --export {{missing}}.x")
        for k in ("text", "empty")
    ),  # fmt: skip
    ("serve record is a file", "serve --record {text} --out {missing}.s"),
    ("serve cert missing", "serve --tls --cert {missing} --key {text} --out {missing}.s"),
]
# Where the message names something else than the bad file: the argument, or the file inside the folder.
NAMED = {
    "play out is a file": "--out",
    "play record empty": "--record",
    "play record text": "--record",
    "fit-proxy output is a folder": "-o",
    "testdrive out is a file": "--out",
    "crossplay out is a file": "--out",
    "report output is a folder": "-o",
    "curves out is a file": "--out",
    "study out is a file": "--out",
    "train out is a file": "--out",
    "lab run out is a file": "--out",
    "lab calibrate output is a folder": "-o",
    "serve out is a file": "--out",
    "serve record is a file": "--record",
    "train resume missing": "--resume",
    "fit-sim output is a folder": "-o",
    "fit-sim report is a file": "--report",
    "train resume text": "--resume",
}

BAD_NUMBERS = ("-3", "0", "nan", "inf", "1e400", "99999999999999999999999")
# (argv before the number, the option, the numbers it refuses); every other argument is fine.
NUMBER_CASES: list[tuple[str, str, tuple[str, ...]]] = [
    ("play --no-render", "--trials", BAD_NUMBERS),
    ("play", "--size", BAD_NUMBERS),
    ("play --no-render", "--seed", ("-3", "nan", "inf", "99999999999999999999999")),
    ("fit-proxy {rec-truncated} --seat tilt_x -o {missing}.p", "--history", BAD_NUMBERS),
    ("fit-proxy {rec-truncated} --seat tilt_x -o {missing}.p", "--epochs", BAD_NUMBERS),
    ("fit-proxy {rec-truncated} --seat tilt_x -o {missing}.p", "--seed", ("-1", "nan")),
    ("crossplay --agents zero --partners zero --out {missing}.o", "--trials", BAD_NUMBERS),
    ("crossplay --agents zero --partners zero --out {missing}.o", "--seed", ("-3", "nan", "1e400")),
    ("curves {rec-truncated} --out {missing}.c", "--block", BAD_NUMBERS),
    ("fit-sim {rec-truncated} -o {missing}.toml", "--rate-filter", ("-3", "nan", "inf", "1e400", "2")),
    ("fit-sim {rec-truncated} -o {missing}.toml", "--latency", ("-3", "nan", "inf", "2", "soon")),
    ("evaluate zero --seat tilt_x --out {missing}.e", "--trials", BAD_NUMBERS),
    ("study --config small", "--jobs", BAD_NUMBERS),
    ("train --protocol pilot", "--seed", ("-3", "nan", "99999999999999999999999")),
    ("train --protocol pilot", "--reward-scale", BAD_NUMBERS),
    ("lab calibrate --tray-body 1 --ball-body 2 -o {missing}.json", "--command-port", BAD_NUMBERS),
    ("lab calibrate --tray-body 1 --ball-body 2 -o {missing}.json", "--data-port", ("-3", "0", "65536", "nan")),
    ("lab calibrate --ball-body 2 -o {missing}.json", "--tray-body", ("-3", "nan", "99999999999999999999999")),
    ("lab calibrate --tray-body 1 -o {missing}.json", "--ball-body", ("-1", "1.5", "nan")),
    ("lab calibrate --tray-body 1 --ball-body 2 -o {missing}.json", "--yaw", ("nan", "inf", "-1e400", "1e22")),
    ("serve --out {missing}.s", "--port", ("-3", "65536", "nan", "1e400", "99999999999999999999999")),
    ("serve --out {missing}.s", "--trials", BAD_NUMBERS),
    ("serve --out {missing}.s", "--max-frames", BAD_NUMBERS),
    ("serve --out {missing}.s", "--max-sessions", (*BAD_NUMBERS, "1025")),
    ("serve --out {missing}.s", "--workers", (*BAD_NUMBERS, "65")),
    ("study-sim {missing}.toml --out {missing}.sim", "--participants", (*BAD_NUMBERS, "100001")),
    ("serve --out {missing}.s", "--k-p", ("-3", "0", "nan", "inf", "1e400")),
    ("serve --out {missing}.s", "--seed", ("-3", "nan", "99999999999999999999999")),
    ("bots http://127.0.0.1:9/", "--n", (*BAD_NUMBERS, "1001")),
    ("bots http://127.0.0.1:9/", "--trials", BAD_NUMBERS),
    ("bots http://127.0.0.1:9/", "--duration", ("-3", "0", "nan", "inf", "1e400")),
]

# Bad values that are not numbers: a partner spec, a name, a pair of arguments that do not go together.
VALUE_CASES: list[tuple[str, str, str]] = [
    ("unknown partner", "play --no-render --tilt-x wizard", "wizard"),
    ("unknown persona", "play --no-render --tilt-x scripted:zorro", "zorro"),
    ("NaN waypoint noise", "play --no-render --tilt-y waypoint:noise=nan", "noise"),
    ("negative waypoint noise", "play --no-render --tilt-y waypoint:noise=-1", "noise"),
    ("unknown partner option", "play --no-render --tilt-y waypoint:speed=2", "speed"),
    ("agent in the wrong seat", "play --no-render --tilt-y learned:{agent}", "tilt_y"),
    ("unknown preset", "play --preset moon", "--preset"),
    ("unknown seat", "fit-proxy {rec-truncated} --seat tilt_z -o {missing}.p", "--seat"),
    ("two agents of one name", "testdrive x={agent} x={agent} --out {missing}.o", "'x'"),
    ("unknown reference", "testdrive {agent} --reference nobody --out {missing}.o", "--reference"),
    ("bad --own item", "crossplay --agents zero --partners zero --own zero --out {missing}.o", "--own"),
    ("empty agent name", "crossplay --agents =zero --partners zero --out {missing}.o", "=zero"),
    ("two sources of one name", "curves a={rec-truncated} a={rec-truncated} --out {missing}.c", "'a'"),
    ("study without a config", "study", "--config"),
    ("fit-sim unknown drive input", "fit-sim {rec-truncated} -o {missing}.toml --drive-input x", "--drive-input"),
    ("evaluate unknown agent", "evaluate wizard --seat tilt_x --out {missing}.e", "wizard"),
    ("evaluate unknown task", "evaluate zero --seat tilt_x --task maze-moon-v1 --out {missing}.e", "maze-moon-v1"),
    ("evaluate unknown suite", "evaluate zero --seat tilt_x --suite eval-v0 --out {missing}.e", "eval-v0"),
    ("evaluate unknown member", "evaluate zero --seat tilt_x --members nobody --out {missing}.e", "nobody"),
    ("unknown shipped protocol", "train --protocol nope", "nope"),
    ("resume with set-up arguments", "train --resume {folder} --partner zero", "--partner"),
    ("a protocol that needs --from", "train --protocol co-learning --out {missing}.t", "--from"),
    ("--from with both seats", "train --protocol co-learning --seat both --from {agent}", "--from"),
    ("--partner with both seats", "train --protocol pilot --seat both --partner zero --out {missing}.t", "--partner"),
    ("serve unknown partner", "serve --partner wizard --out {missing}.s", "wizard"),
    ("serve both seats and a partner", "serve --seat both --partner zero --out {missing}.s", "--seat both"),
    ("serve both seats and a protocol", "serve --seat both --protocol pilot --out {missing}.s", "--seat both"),
    ("serve partner and protocol", "serve --partner zero --protocol pilot --out {missing}.s", "--protocol"),
    ("serve from without a protocol", "serve --from {agent} --out {missing}.s", "--from"),
    ("serve a protocol that needs --from", "serve --protocol co-learning --out {missing}.s", "--from"),
    ("serve a policy-only agent", "serve --protocol co-learning --from {agent} --out {missing}.s", "policy-only"),
    ("serve a participant id with a path", "serve --participant ../../etc --out {missing}.s", "--participant"),
    ("serve cert without --tls", "serve --cert {text} --key {text} --out {missing}.s", "--cert"),
    ("serve unknown seat", "serve --seat tilt_z --out {missing}.s", "--seat"),
    ("serve an address that cannot be bound", "serve --host 256.0.0.1 --out {missing}.s", "256.0.0.1"),
    ("bots an unknown persona", "bots http://127.0.0.1:9/ --persona wizard", "wizard"),
    ("bots a server that is not there", "bots http://127.0.0.1:9/", "127.0.0.1:9"),
    ("serve a public url that is no url", "serve --public-url lab.example.org --out {missing}.s", "--public-url"),
    ("serve a public url with a query", "serve --public-url https://x.org/?a=1 --out {missing}.s", "--public-url"),
    ("serve a study with a partner", "serve --study {demo} --partner zero --out {missing}.s", "--partner"),
    ("serve a study with a seat", "serve --study {demo} --seat tilt_x --out {missing}.s", "--seat"),
    ("serve a study on workers", "serve --study {demo} --workers 2 --out {missing}.s", "--workers"),
    ("serve a database without a study", "serve --db sqlite:///x.sqlite --out {missing}.s", "--study"),
    ("report a simulation that is none", "report {folder} --simulated {text}", "--simulated"),
    ("serve a root path with no slash", "serve --root-path maze --out {missing}.s", "--root-path"),
    ("serve a root path with a quote", "serve --root-path '/ma\"ze' --out {missing}.s", "--root-path"),
    ("--from of the other seat", "train --protocol co-learning --seat tilt_y --from {agent}", "--from"),
    ("bad --handheld item", "lab calibrate --tray-body 1 --ball-body 2 --handheld tilt_y:4 -o {missing}.j", "SEAT=ID"),
    ("one body twice", "lab calibrate --tray-body 1 --ball-body 1 -o {missing}.j", "--ball-body"),
    ("one port twice", "lab calibrate --tray-body 1 --ball-body 2 --data-port 1510 -o {missing}.j", "--data-port"),
    ("no subcommand", "", "COMMAND"),
    ("unknown subcommand", "fly", "fly"),
    ("no lab step", "lab", "STEP"),
]


@pytest.fixture(scope="module")
def agent(files, tmp_path_factory):
    """A policy-only agent file for tilt_x, on the paper's maze."""
    from coplay.core.config import MazeConfig
    from trainers.checkpoint import save_checkpoint
    from trainers.config import SACConfig
    from trainers.sac import SACTrainer

    trainer = SACTrainer(SACConfig(), seat="tilt_x", maze=MazeConfig())
    return save_checkpoint(tmp_path_factory.mktemp("agent") / "agent-tilt_x.pt", trainer, full=False)


DEMO_STUDY = Path(__file__).resolve().parent.parent / "examples" / "online" / "demo" / "study.toml"


def _argv(template: str, files: dict[str, Path], **more: Path) -> list[str]:
    """The words of ``template`` with each {NAME} replaced by that file's path."""
    for name, path in {**files, "demo": DEMO_STUDY, **more}.items():
        template = template.replace("{" + name + "}", str(path))
    assert "{" not in template, template
    return template.split()


def run(argv: list[str], capsys) -> tuple[int, str, str]:
    """``coplay ARGV`` in this process: its exit status, stdout and stderr."""
    try:
        code = main(argv)
    except SystemExit as done:  # argparse refuses an argument by exiting
        code = done.code if isinstance(done.code, int) else 1
    out, err = capsys.readouterr()
    return code, out, err


def check_refused(code: int, out: str, err: str, names: str) -> None:
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, (code, err)
    assert 1 <= len(lines) <= 2, err
    assert names in err, f"the message does not name {names!r}: {err}"
    assert "Traceback" not in err, err
    assert not [phrase for phrase in UNSAFE if phrase in err.lower()], err
    assert out == "", f"it printed before it refused: {out!r}"


@pytest.mark.parametrize("case, template", FILE_CASES, ids=[case for case, _ in FILE_CASES])
def test_a_bad_file_is_refused_naming_it(case, template, files, agent, capsys):
    argv = _argv(template, files, agent=agent)
    kind = case.rsplit(" ", 1)[-1]
    named = NAMED.get(case) or str(files.get(kind, "")) or argv[-1]
    code, out, err = run(argv, capsys)
    check_refused(code, out, err, named)


NUMBERS = [(f"{option} {value} ({prefix.split()[0]})", prefix, option, value)
           for prefix, option, values in NUMBER_CASES for value in values]  # fmt: skip


@pytest.mark.parametrize("case, prefix, option, value", NUMBERS, ids=[n[0] for n in NUMBERS])
def test_a_bad_number_is_refused_naming_the_argument(case, prefix, option, value, files, capsys):
    code, out, err = run([*_argv(prefix, files), option, value], capsys)
    check_refused(code, out, err, f"argument {option}")


@pytest.mark.parametrize("case, template, names", VALUE_CASES, ids=[c[0] for c in VALUE_CASES])
def test_a_bad_value_is_refused_naming_it(case, template, names, files, agent, capsys):
    code, out, err = run(_argv(template, files, agent=agent), capsys)
    check_refused(code, out, err, names)


def test_every_subcommand_is_in_the_table():
    """Each subcommand (and lab step) has bad-input cases above, and its help shows."""
    table = " ".join(t for _, t in FILE_CASES) + " " + " ".join(p for p, _, _ in NUMBER_CASES)
    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    assert sorted(commands) == sorted(m.__name__.rsplit(".", 1)[-1].replace("_", "-") for m in SUBCOMMANDS)
    for name in commands:
        assert f"{name} " in table, f"no bad-input case for coplay {name}"
    for step in ("lab run", "lab calibrate"):
        assert step in table


@pytest.mark.parametrize("command", ["", "play", "fit-proxy", "testdrive", "crossplay", "report", "curves", "study",
                                     "train", "lab", "lab run", "lab calibrate", "serve", "bots"])  # fmt: skip
def test_help_shows_for_every_subcommand(command, capsys):
    with pytest.raises(SystemExit) as done:
        main([*command.split(), "--help"])
    assert done.value.code == 0
    assert f"usage: coplay {command}".rstrip() in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, names",
    [
        (["play", "--trials", "-3"], "--trials"),
        (["testdrive", "x=/etc/passwd", "--out", "{out}"], "/etc/passwd"),
        (["lab", "calibrate", "--tray-body", "1", "--ball-body", "2", "-o", "{folder}"], "-o"),
    ],
    ids=["play --trials -3", "testdrive x=/etc/passwd", "lab calibrate -o FOLDER"],
)
def test_the_real_command_exits_2_with_one_line(argv, names, tmp_path):
    if "/etc/passwd" in argv[1] and not Path("/etc/passwd").is_file():
        pytest.skip("no /etc/passwd here")
    argv = [a.format(out=tmp_path / "out", folder=tmp_path) for a in argv]
    done = subprocess.run([sys.executable, "-m", "coplay.cli", *argv], capture_output=True, text=True, timeout=120)
    check_refused(done.returncode, done.stdout, done.stderr, names)


def test_the_console_script_is_the_cli_main():
    script = Path(sys.executable).with_name("coplay")
    if not script.exists():
        pytest.skip("coplay is not installed as a console script next to this Python")
    done = subprocess.run([str(script), "play", "--size", "nan"], capture_output=True, text=True, timeout=60)
    check_refused(done.returncode, done.stdout, done.stderr, "--size")


@pytest.mark.timeout(60, method="thread")
def test_motive_not_answering_ends_a_lab_step_in_one_line_not_a_traceback(tmp_path, capsys):
    # Nobody serves NatNet on these loopback ports: the mocap client waits its connect timeout, then gives up.
    argv = ["lab", "calibrate", "--unicast", "--command-port", "45991", "--data-port", "45992"]
    code, out, err = run([*argv, "--tray-body", "1", "--ball-body", "2", "-o", str(tmp_path / "c.json")], capsys)
    assert code != 0 and out == "" and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1 and "no answer from NatNet server 127.0.0.1" in err, err
    assert not (tmp_path / "c.json").exists()
