"""``coplay play``: simulated trials with a partner in each seat, printed as a table, rendered and recorded."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from coplay.cli.arguments import add_preset_argument, add_seed, check_output_folder, count, integer, partner_help
from coplay.env import SEATS


def add_parser(commands: Any) -> None:
    play = commands.add_parser(
        "play",
        help="play simulated trials with a partner in each seat",
        describe=partner_help,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    for seat in SEATS:
        flag = f"--{seat.replace('_', '-')}"
        play.add_argument(flag, default="scripted:expert", help=f"partner for {seat} (default %(default)s)")
    play.add_argument("--trials", type=count, default=6, help="number of trials (default %(default)s)")
    add_preset_argument(play)
    add_seed(play, help="seed of the session")
    play.add_argument("--out", default="coplay-out", help="folder for the rendered trial (default %(default)s)")
    play.add_argument("--size", type=integer(16, 4096), default=320,
                      help="rendered picture size in pixels (default %(default)s)")  # fmt: skip
    play.add_argument("--no-render", action="store_true", help="do not render the first trial")
    play.add_argument("--record", metavar="DIR", help="record every frame into this session folder")
    play.add_argument("--append", action="store_true", help="add to the recording in --record DIR instead of refusing")
    play.add_argument("--participant", help="participant id, for the recording's manifest")
    play.add_argument("--notes", default="", help="free-form notes, for the recording's manifest")
    play.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np
    from tqdm import tqdm

    from coplay.core.rendering import save_frames
    from coplay.env import MazeEnv
    from coplay.play import Summary, iter_trials
    from coplay.play.recording import Recorder
    from partners import make_partner

    if not args.no_render:
        check_output_folder(args.out, "--out")
    if args.record:
        check_output_folder(args.record, "--record")
    env = MazeEnv(preset=args.preset, render_mode=None if args.no_render else "rgb_array", render_size=args.size)
    partners = {seat: make_partner(getattr(args, seat), env.config, seat=seat) for seat in SEATS}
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
    frames: list[np.ndarray] = []

    def capture(env: MazeEnv, trial: int) -> None:
        if trial == 0 and not args.no_render:
            frame = env.render()
            if frame is not None:
                frames.append(frame)

    seats = ", ".join(f"{seat} = {partners[seat].name}" for seat in SEATS)
    print(f"coplay play: preset {args.preset}, {seats}")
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
