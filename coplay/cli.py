"""The ``coplay`` command."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from coplay.config import PRESETS


def _play(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from coplay.env import MazeEnv
    from coplay.play import Summary, iter_trials
    from coplay.recording import Recorder
    from coplay.rendering import save_frames
    from partners import make_partner

    env = MazeEnv(preset=args.preset, render_mode=None if args.no_render else "rgb_array", render_size=args.size)
    partners = {
        "tilt_x": make_partner(args.tilt_x, env.config, seat="tilt_x"),
        "tilt_y": make_partner(args.tilt_y, env.config, seat="tilt_y"),
    }
    recorder = None
    if args.record:
        recorder = Recorder(
            args.record,
            config=env.config,
            partners=partners,
            participant=args.participant,
            notes=args.notes,
            append=args.append,
        )
    frames = []

    def capture(env: MazeEnv, trial: int) -> None:
        if trial == 0 and not args.no_render:
            frames.append(env.render())

    print(f"coplay play: preset {args.preset}, tilt_x = {partners['tilt_x'].name}, tilt_y = {partners['tilt_y'].name}")
    print(f"{'trial':>5} {'corner':>6} {'frames':>6} {'score':>5}  result")
    results = []
    with tqdm(total=args.trials, unit="trial", disable=None, leave=False) as bar:
        for r in iter_trials(env, partners, args.trials, recorder=recorder, seed=args.seed, on_step=capture):
            results.append(r)
            result = "goal" if r.success else "timeout"
            tqdm.write(f"{r.trial:>5} {str(r.start_corner):>6} {r.frames:>6} {r.score:>5}  {result}")
            bar.update()
            bar.set_postfix(score=r.score, success=f"{sum(x.success for x in results)}/{len(results)}")
    summary = Summary.of(results)
    if results:
        print(
            f"{summary.trials} trials: success {100 * summary.success_rate:.0f}%, "
            f"mean score {summary.mean_score:.1f} +- {summary.score_sem:.1f} (SEM), "
            f"mean frames {summary.mean_frames:.1f}"
        )
    if recorder is not None:
        print(f"recorded {len(results)} trials in {recorder.directory}")
    if frames:
        out = Path(args.out)
        gif = save_frames(frames, out / "trial_000.gif", fps=env.metadata["render_fps"])
        # Eight pictures from the first to the last frame, the end of the trial included.
        picks = sorted({round(i * (len(frames) - 1) / 7) for i in range(8)})
        strip = save_frames([frames[i] for i in picks], out / "trial_000_strip.png")
        print(f"saved {gif} ({len(frames)} frames) and {strip}")
    env.close()
    return 0


def _fit_proxy(args: argparse.Namespace) -> int:
    from partners.proxy import ProxyPartner

    proxy = ProxyPartner.fit(args.recordings, args.seat, history=args.history, epochs=args.epochs, seed=args.seed)
    path = proxy.save(args.output)
    s = proxy.settings
    error = proxy.action_error(args.recordings)
    print(
        f"cloned {args.seat} from {s['trials']} trials ({s['frames']} frames), learning its {s['target']}: "
        f"action MSE on them {error:.5f}, residual spread {s['residual_spread']:.4f}"
    )
    print(f"saved {path}; play it with --{args.seat.replace('_', '-')} proxy:{path}")
    return 0


def _testdrive(args: argparse.Namespace) -> int:
    from coplay.analysis.testdrive_output import run_testdrive

    named = _named_specs(args.agents, kind="learned", what="agents", form="NAME=PATH")
    written = run_testdrive({name: spec.removeprefix("learned:") for name, spec in named.items()}, args.out,
                            reference=args.reference)  # fmt: skip
    print("wrote " + ", ".join(str(p) for p in written.values()))
    return 0


def _named_specs(
    specs: list[str], *, kind: str | None = None, what: str = "players", form: str = "NAME=SPEC"
) -> dict[str, str]:
    """``[NAME=]SPEC`` items by name; a learned agent is named after its folder and file by default.

    With ``kind``, a spec without that prefix gets it (``coplay testdrive`` takes bare checkpoint paths).
    """
    named: dict[str, str] = {}
    for item in specs:
        name, sep, spec = item.partition("=") if "=" in item.split(":", 1)[0] else ("", "", item)
        if kind is not None and not spec.startswith(f"{kind}:"):
            spec = f"{kind}:{spec}"
        if not sep:
            spec_kind, _, path = spec.partition(":")
            name = f"{Path(path).parent.name}/{Path(path).stem}" if spec_kind == "learned" else spec
        if name in named:
            raise ValueError(f"two {what} are named {name!r}: name them, as in {form}")
        named[name] = spec
    return named


def _crossplay(args: argparse.Namespace) -> int:
    import random as stdlib_random

    from coplay.analysis.crossplay_output import run_crossplay

    own = dict(item.split("=", 1) for item in args.own or [] if "=" in item)
    if len(own) != len(args.own or []):
        raise ValueError(f"--own takes PARTNER=AGENT items (their names in --partners and --agents), got {args.own}")
    seed = args.seed if args.seed is not None else stdlib_random.randrange(2**31)
    written = run_crossplay(
        _named_specs(args.agents), _named_specs(args.partners), args.out,
        trials=args.trials, seat=args.seat, seed=seed, order=args.order, swap=args.swap, own=own, preset=args.preset,
    )  # fmt: skip
    print(f"cross-play seed {seed}; wrote " + ", ".join(str(p) for p in written.values()))
    return 0


def _report(args: argparse.Namespace) -> int:
    from coplay.analysis.report import build_report

    page = build_report(args.folder)
    output = Path(args.output)
    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text(page)
    print(f"wrote {output} ({len(page) / 1e6:.1f} MB, figures embedded)")
    return 0


def _curves(args: argparse.Namespace) -> int:
    import pandas as pd

    from coplay.analysis.curves import colearning_curve, history_of, plot_colearning_curve
    from trainers.curves import block_success, plot_runs

    if args.block <= 0:
        raise ValueError(f"--block must be > 0, got {args.block}")
    named = {}
    for item in args.sources:
        name, sep, folder = item.partition("=")
        name, folder = (name, folder) if sep else (Path(item).name, item)
        if name in named:
            raise ValueError(f"two sources are named {name!r}: name them, as in NAME=DIR")
        named[name] = folder
    histories = {name: history_of(folder) for name, folder in named.items()}
    out = Path(args.out)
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


def _study(args: argparse.Namespace) -> int:
    from coplay.analysis.study_config import config_path, load_study_config

    if args.show_config:
        print(config_path(args.show_config).read_text(), end="")
        return 0
    if not args.config:
        raise ValueError("give --config NAME|FILE (or --show-config NAME)")
    config = load_study_config(args.config)
    from coplay.analysis.study import run_study

    run_study(config, args.out or f"runs/study-{config.name}", jobs=args.jobs, progress=not args.no_progress)
    return 0


def partner_help() -> str:
    from partners import registry

    return registry.__doc__.split("\n\n", 1)[1]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="coplay", description="The collaborative maze: play, train and analyse.")
    commands = parser.add_subparsers(dest="command", required=True)

    play = commands.add_parser(
        "play",
        help="play simulated trials with a partner in each seat",
        description=partner_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    play.add_argument("--tilt-x", default="scripted:expert", help="partner for tilt_x (theta) (default %(default)s)")
    play.add_argument("--tilt-y", default="scripted:expert", help="partner for tilt_y (phi) (default %(default)s)")
    play.add_argument("--trials", type=int, default=6, help="number of trials (default %(default)s)")
    play.add_argument("--preset", default="paper", choices=sorted(PRESETS), help="maze variant (default %(default)s)")
    play.add_argument("--seed", type=int, default=0, help="seed of the session (default %(default)s)")
    play.add_argument("--out", default="coplay-out", help="folder for the rendered trial (default %(default)s)")
    play.add_argument("--size", type=int, default=320, help="rendered picture size in pixels (default %(default)s)")
    play.add_argument("--no-render", action="store_true", help="do not render the first trial")
    play.add_argument("--record", metavar="DIR", help="record every frame into this session folder")
    play.add_argument("--append", action="store_true", help="add to the recording in --record DIR instead of refusing")
    play.add_argument("--participant", help="participant id, for the recording's manifest")
    play.add_argument("--notes", default="", help="free-form notes, for the recording's manifest")
    play.set_defaults(run=_play)

    fit = commands.add_parser("fit-proxy", help="clone one seat of recordings into a ProxyPartner file")
    fit.add_argument("recordings", nargs="+", metavar="DIR", help="recorded session folders")
    fit.add_argument("--seat", required=True, choices=["tilt_x", "tilt_y"], help="the seat to clone")
    fit.add_argument("-o", "--output", required=True, metavar="FILE", help="where to save the proxy")
    fit.add_argument("--history", type=int, default=3, help="frames of observations it sees (default %(default)s)")
    fit.add_argument("--epochs", type=int, default=60, help="training epochs (default %(default)s)")
    fit.add_argument("--seed", type=int, default=0, help="training seed (default %(default)s)")
    fit.set_defaults(run=_fit_proxy)

    drive = commands.add_parser(
        "testdrive",
        help="every agent's mean action on the paper's 1,265,625-state grid, and their correlations",
    )
    drive.add_argument("agents", nargs="+", metavar="[NAME=]CHECKPOINT", help="agent checkpoints (agent-SEAT.pt)")
    drive.add_argument("--out", required=True, metavar="DIR", help="output folder")
    drive.add_argument("--reference", metavar="NAME", help="draw each agent's per-cell correlation with this one")
    drive.set_defaults(run=_testdrive)

    cross = commands.add_parser(
        "crossplay",
        help="every agent with every partner, agents in a random order per partner",
        description=partner_help().replace("for --tilt-x and --tilt-y", "for --agents and --partners"),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    cross.add_argument("--seat", default="tilt_x", choices=["tilt_x", "tilt_y"], help="the agents' seat")
    cross.add_argument("--agents", nargs="+", required=True, metavar="[NAME=]SPEC", help="players for the seat")
    cross.add_argument("--partners", nargs="+", required=True, metavar="[NAME=]SPEC", help="players for the other")
    cross.add_argument("--trials", type=int, default=10, help="trials per pairing (default %(default)s)")
    cross.add_argument("--order", default="random", choices=["random", "given"], help="agent order per partner")
    cross.add_argument("--seed", type=int, help="seed of the orders and games (default: drawn, and recorded)")
    cross.add_argument("--swap", action="store_true", help="also play every pairing with the seats swapped")
    cross.add_argument(
        "--own",
        nargs="+",
        metavar="PARTNER=AGENT",
        help="the paper's test: the partner plays their own agent first and last, and the agents nobody owns "
        "in between (names as in --partners and --agents)",
    )
    cross.add_argument("--preset", default="paper", choices=sorted(PRESETS), help="maze variant (default paper)")
    cross.add_argument("--out", required=True, metavar="DIR", help="output folder")
    cross.set_defaults(run=_crossplay)

    report = commands.add_parser("report", help="one self-contained HTML page of every result found in a folder")
    report.add_argument("folder", metavar="DIR", help="a folder of training runs, test-drives and cross-plays")
    report.add_argument("-o", "--output", default="report.html", help="the HTML file (default %(default)s)")
    report.set_defaults(run=_report)

    curves = commands.add_parser(
        "curves", help="learning curves over training runs or recorded sessions: success per block, test scores"
    )
    curves.add_argument("sources", nargs="+", metavar="[NAME=]DIR", help="training-run or recording folders")
    curves.add_argument("--out", required=True, metavar="DIR", help="output folder")
    curves.add_argument("--block", type=int, default=10, help="training trials per block (default %(default)s)")
    curves.set_defaults(run=_curves)

    study = commands.add_parser(
        "study",
        help="the paper's whole study in simulation: training runs, cross-play, test-drive and the report",
        description="Runs a study config: `paper` (the paper's study; 13.4 minutes on 2 cores here), `small` "
        "(every part, a few trials each) or a TOML file of your own (start from --show-config paper). Running it "
        "again into the same --out continues an interrupted study.",
    )
    study.add_argument("--config", metavar="NAME|FILE", help="a shipped study (paper, small) or a TOML file")
    study.add_argument("--out", metavar="DIR", help="output folder (default runs/study-NAME)")
    study.add_argument("--jobs", type=int, help="processes for the training runs (default: the config's)")
    study.add_argument("--show-config", metavar="NAME", help="print a shipped study config and exit")
    study.add_argument("--no-progress", action="store_true", help="no progress bars")
    study.set_defaults(run=_study)

    from coplay.hardware.command import add_parser as add_lab_parser
    from trainers.command import add_parser as add_train_parser

    add_lab_parser(commands)

    add_train_parser(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except (ValueError, FileExistsError, FileNotFoundError, ConnectionError, TimeoutError) as error:
        print(f"coplay {args.command}: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
