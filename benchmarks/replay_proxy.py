"""How faithfully replays and proxies stand in for a recorded person, as JSON.

Records an expert (tilt_x) with an intermediate (tilt_y), then puts back in
tilt_y: a closed-loop replay next to the same expert with the same seeds and
re-seeded, an open-loop replay re-seeded, and a proxy cloned from the first
50 trials (action error on the other 20 against a constant predictor, and
play next to the expert, with and without its noise).

    python benchmarks/replay_proxy.py [--trials 70]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine  # noqa: E402

import coplay  # noqa: E402
from coplay.play import Summary, run_trials  # noqa: E402
from coplay.play.recording import Recorder, load  # noqa: E402
from partners import ProxyPartner, ReplayPartner, ScriptedHuman  # noqa: E402

SEED = 31


def summary(results: list) -> dict:
    return {k: round(v, 4) for k, v in dataclasses.asdict(Summary.of(results)).items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=70)
    parser.add_argument("--train", type=int, default=50)
    args = parser.parse_args()
    out: dict = {"benchmark": "replay_proxy", "trials": args.trials}
    with tempfile.TemporaryDirectory() as tmp:
        env = coplay.parallel_env()
        partners = {"tilt_x": ScriptedHuman("expert"), "tilt_y": ScriptedHuman("intermediate")}
        recorder = Recorder(Path(tmp) / "h", config=env.config, partners=partners)
        original = run_trials(env, partners, args.trials, recorder=recorder, seed=SEED)
        recording = load(Path(tmp) / "h")
        out["original"] = summary(original)

        def with_expert(partner, seed):
            return run_trials(
                coplay.parallel_env(), {"tilt_x": ScriptedHuman("expert"), "tilt_y": partner}, args.trials, seed=seed
            )

        same = with_expert(ReplayPartner(recording, "tilt_y"), SEED)
        out["closed_loop_same_seeds"] = summary(same) | {
            "same_frames": [r.frames for r in same] == [r.frames for r in original]
        }
        out["closed_loop_reseeded"] = summary(with_expert(ReplayPartner(recording, "tilt_y"), SEED + 1))
        out["open_loop_reseeded"] = summary(with_expert(ReplayPartner(recording, "tilt_y", "open-loop"), SEED + 1))

        train, held_out = load(recording.path), load(recording.path)
        train.trials, held_out.trials = train.trials[: args.train], held_out.trials[args.train :]
        proxy = ProxyPartner.fit([train], "tilt_y", seed=0)
        predicted, recorded = proxy.predicted_actions([held_out])
        train_actions = np.clip(
            np.concatenate([t.table.column("action_tilt_y").to_numpy() for t in train.trials]), -1, 1
        )
        out["proxy_held_out_action_mse"] = round(float(np.mean((predicted - recorded) ** 2)), 6)
        out["constant_held_out_action_mse"] = round(float(np.mean((train_actions.mean() - recorded) ** 2)), 6)
        out["proxy_next_to_expert"] = summary(with_expert(proxy, SEED + 1))
        proxy.stochastic = False
        out["noise_free_proxy_next_to_expert"] = summary(with_expert(proxy, SEED + 1))
    out["machine"] = machine()
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
