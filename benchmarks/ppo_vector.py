"""Stable-Baselines3 PPO trains one seat on the batched mazes, against PPO on SB3's own DummyVecEnv.

SB3 steps its own ``VecEnv`` API, not Gymnasium's vector one, so a thin
adapter (``SeatVecEnv`` below) puts ``coplay.play.seat_vector.SeatVectorEnv`` behind
it: observations (N, 8), ``dones``, and each finished world's last observation
in ``infos[i]["terminal_observation"]`` as SB3 expects. The same PPO (same
seed, hyperparameters and frames) also runs on ``DummyVecEnv`` of N
``SingleSeatEnv``, the standard way; both learn ``tilt_x`` next to
``scripted:expert``. Prints the training frames/s of each, their ratio, and the
success of each trained policy over ``--eval-trials`` trials (mean action).
Needs ``pip install -e ".[bench]"``.

    python benchmarks/ppo_vector.py [--num-envs 16] [--frames 32768] [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from coplay import SingleSeatEnv
from coplay.play.seat_vector import SeatVectorEnv
from partners.batched import batched_partner
from partners.registry import make_partner


class SeatVecEnv(VecEnv):
    """``SeatVectorEnv`` as an SB3 ``VecEnv``."""

    def __init__(self, env: SeatVectorEnv) -> None:
        self.env = env
        super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)
        self._actions: np.ndarray | None = None
        self._seed: int | None = None

    def reset(self) -> np.ndarray:
        obs, _ = self.env.reset(seed=self._seed)
        self._seed = None
        return obs

    def seed(self, seed: int | None = None) -> list[int | None]:
        self._seed = seed
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float32).reshape(self.num_envs, 1)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        assert self._actions is not None
        obs, rewards, terminated, truncated, info = self.env.step(self._actions)
        dones = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(dones):
            infos[i] = {
                "terminal_observation": info["final_obs"][i],
                "TimeLimit.truncated": bool(truncated[i] and not terminated[i]),
                "success": bool(terminated[i]),
            }
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.env.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self.env, attr_name)] * self.num_envs

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self.env, attr_name, value)

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any) -> list[Any]:
        return [getattr(self.env, method_name)(*args, **kwargs)]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False] * self.num_envs


def train(venv: VecEnv, frames: int, seed: int) -> tuple[PPO, float]:
    model = PPO("MlpPolicy", venv, n_steps=256, batch_size=512, n_epochs=4, seed=seed, verbose=0, device="cpu")
    began = time.perf_counter()
    model.learn(total_timesteps=frames)
    return model, time.perf_counter() - began


def success(model: PPO, trials: int, seed: int) -> float:
    env = SingleSeatEnv(make_partner("scripted:expert"), "tilt_x")
    wins = 0
    for trial in range(trials):
        obs, _ = env.reset(seed=seed + trial)
        while True:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                wins += terminated
                break
    return wins / trials


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--frames", type=int, default=32768)
    parser.add_argument("--threads", type=int, default=2, help="threads of the vector env")
    parser.add_argument("--eval-trials", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    n = args.num_envs
    vector = SeatVecEnv(
        SeatVectorEnv(n, batched_partner("scripted:expert", n, seat="tilt_y"), "tilt_x", threads=args.threads)
    )
    dummy = DummyVecEnv([lambda: SingleSeatEnv(make_partner("scripted:expert"), "tilt_x") for _ in range(n)])
    results = {}
    for name, venv in (("vector_env", vector), ("dummy_vec_env", dummy)):
        model, seconds = train(venv, args.frames, args.seed)
        results[name] = {
            "seconds": round(seconds, 2),
            "frames_per_s": round(args.frames / seconds),
            "success": success(model, args.eval_trials, seed=10_000),
        }
        venv.close()
    print(
        json.dumps(
            {
                "benchmark": "ppo_vector",
                "num_envs": n,
                "frames": args.frames,
                "threads": args.threads,
                "results": results,
                "speedup": round(results["dummy_vec_env"]["seconds"] / results["vector_env"]["seconds"], 3),
            }
        )
    )


if __name__ == "__main__":
    main()
