"""coplay's SAC against Stable-Baselines3's SAC: same protocol, partner, networks, frames and updates.

Both learn the ``tilt_x`` seat next to the same partner through a pilot-like
protocol (train steps with one update per frame when each trial ends, offline
steps, tests): coplay through ``ProtocolRun``, SB3 on ``coplay.SingleSeatEnv``
with the same observation scales and reward scale, 2 x 32 tanh networks,
lr 1e-3, batch 128, gamma 0.99, tau 0.005, target entropy -1, an unbounded
buffer, ``train_freq=(1, "episode")`` with ``gradient_steps=-1`` (one update
per frame, after the trial) and ``model.train`` for offline updates. SB3's SAC
has no value network (it is SAC v2); coplay runs its default, v1. Prints wall
times, final success over ``--final-trials`` test trials (mean action), and
their ratios. Needs ``pip install -e ".[bench]"``.

    python benchmarks/vs_sb3.py --protocol pilot --partner scripted:expert --seed 0 --reward-scale 0.1
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine  # noqa: E402
from learning import FINAL_SEED_OFFSET, one_run  # noqa: E402


def sb3_run(protocol_name: str, partner: str, seed: int, reward_scale: float, final_trials: int) -> dict:
    import gymnasium as gym
    import numpy as np
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    from coplay import SingleSeatEnv
    from partners.registry import make_partner
    from trainers.networks import observation_scales
    from trainers.protocol import load_protocol

    torch.set_num_threads(1)
    protocol = load_protocol(protocol_name)
    for step in protocol.schedule():
        if step.kind == "train" and (step.updates_per_trial or step.updates_per_frame not in (0, 1)):
            raise SystemExit(f"vs_sb3 runs pilot-like protocols (0 or 1 update per frame), not {protocol.name}")

    def make_env(seat_seed: int) -> gym.Env:
        env = SingleSeatEnv(make_partner(partner, seat="tilt_y"), seat="tilt_x")
        scales = observation_scales(env.maze.config)
        space = gym.spaces.Box(env.observation_space.low / scales, env.observation_space.high / scales)
        env = gym.wrappers.TransformObservation(env, lambda o: (o / scales).astype(np.float32), space)
        env = gym.wrappers.TransformReward(env, lambda r: r * reward_scale)
        env.reset(seed=seat_seed)
        return env

    class StopAfter(BaseCallback):
        """Stop at the end of the trial in which ``frames`` frames or ``trials`` trials are reached."""

        def __init__(self, frames: int = 0, trials: int = 0) -> None:
            super().__init__()
            self.frames, self.trials, self.seen, self.ended = frames, trials, 0, 0

        def _on_step(self) -> bool:
            self.seen += 1
            if self.locals["dones"][0]:
                self.ended += 1
                return not ((self.frames and self.seen >= self.frames) or (self.trials and self.ended >= self.trials))
            return True

    def test(model: SAC, n: int, test_seed: int) -> dict:
        env = make_env(test_seed)
        wins, scores = [], []
        obs, _ = env.reset(seed=test_seed)
        for _ in range(n):
            done = False
            while not done:
                action, _ = model.predict(obs, deterministic=True)
                obs, _, terminated, truncated, info = env.step(action)
                done = terminated or truncated
            wins.append(info["success"])
            scores.append(info["score"])
            obs, _ = env.reset()
        return {"success_rate": float(np.mean(wins)), "mean_score": float(np.mean(scores))}

    start = time.perf_counter()
    model = SAC(
        "MlpPolicy",
        make_env(seed),
        learning_rate=1e-3,
        buffer_size=1_000_000,
        learning_starts=0,
        batch_size=128,
        tau=0.005,
        gamma=0.99,
        train_freq=(1, "episode"),
        gradient_steps=-1,
        target_entropy=-1.0,
        policy_kwargs={"net_arch": [32, 32], "activation_fn": torch.nn.Tanh},
        seed=seed,
        device="cpu",
    )
    curve, updates = [], 0
    for step in protocol.schedule():
        if step.kind == "train":
            model.gradient_steps = -1 if step.updates_per_frame else 0
            before = model.num_timesteps
            model.learn(10**9, callback=StopAfter(step.frames, step.trials), reset_num_timesteps=False)
            updates += (model.num_timesteps - before) * step.updates_per_frame
        elif step.kind == "offline":
            model.train(gradient_steps=step.updates, batch_size=model.batch_size)
            updates += step.updates
        elif step.agent is None:
            curve.append({"frames": model.num_timesteps, **test(model, step.trials, seed + 1)})
    train_s = time.perf_counter() - start
    return {
        "train_seconds": round(train_s, 1),
        "frames": model.num_timesteps,
        "updates": updates,
        "curve": curve,
        "final_test": test(model, final_trials, FINAL_SEED_OFFSET + seed),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--protocol", default="pilot")
    parser.add_argument("--partner", default="scripted:expert")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--reward-scale", type=float, default=0.1)
    parser.add_argument("--no-compile", action="store_true", help="coplay's eager update instead of the compiled one")
    parser.add_argument("--final-trials", type=int, default=100)
    args = parser.parse_args()
    sac = {"reward_scale": args.reward_scale, "compile": not args.no_compile}
    with tempfile.TemporaryDirectory() as out:
        ours = one_run(args.protocol, "tilt_x", args.partner, args.seed, out, sac, args.final_trials)
    theirs = sb3_run(args.protocol, args.partner, args.seed, args.reward_scale, args.final_trials)
    print(
        json.dumps(
            {
                "machine": machine(),
                "protocol": args.protocol,
                "partner": args.partner,
                "seed": args.seed,
                "coplay": {k: ours[k] for k in ("train_seconds", "frames", "updates", "curve", "final_test", "sac")},
                "sb3": theirs,
                "wall_time_ratio_coplay_over_sb3": round(ours["train_seconds"] / theirs["train_seconds"], 3),
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
