"""What ``sb3_sac.py`` and ``sb3_ppo.py`` share: the env, the training log, the command line, and the saved
model as a coplay partner for ``coplay evaluate``.

Each example imports it as ``sb3_common`` (it puts its own folder on ``sys.path`` first); copy this file with
the example.
"""

from __future__ import annotations

import argparse
import functools
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback

from coplay import MazeConfig, SingleSeatEnv
from coplay.core.errors import ConfigError
from coplay.play.partner import PartnerBase, PartnerDescription
from partners import make_partner
from trainers.networks import observation_scales

REWARD_SCALE = 0.1
# The scales of the maze the agent was trained on: an evaluation on another task scales as training did.
SCALES = observation_scales(MazeConfig())


def make_env(seat: str, partner: str) -> gym.Env:
    """The seat as a Gymnasium env, ``partner`` in the other seat; observations scaled and rewards scaled."""
    other = "tilt_y" if seat == "tilt_x" else "tilt_x"
    env: gym.Env = SingleSeatEnv(make_partner(partner, seat=other), seat=seat)
    box = env.observation_space
    assert isinstance(box, gym.spaces.Box)
    space = gym.spaces.Box(box.low / SCALES, box.high / SCALES)
    env = gym.wrappers.TransformObservation(env, lambda o: (o / SCALES).astype(np.float32), space)
    return gym.wrappers.TransformReward(env, lambda r: REWARD_SCALE * float(r))


class TrialLog(BaseCallback):
    """Prints the success rate and mean score of the last ``every`` training trials (the count ``width`` wide)."""

    def __init__(self, every: int, width: int = 4) -> None:
        super().__init__()
        self.every, self.width = every, width
        self.successes: list[bool] = []
        self.scores: list[int] = []

    def _on_step(self) -> bool:
        for done, info in zip(self.locals["dones"], self.locals["infos"], strict=True):
            if done:
                self.successes.append(bool(info["success"]))
                self.scores.append(int(info["score"]))
                if len(self.scores) % self.every == 0:
                    print(
                        f"frames {self.num_timesteps:>7,}  trials {len(self.scores):>{self.width}}  "
                        f"last {self.every}: success {np.mean(self.successes[-self.every :]):.0%}, "
                        f"mean score {np.mean(self.scores[-self.every :]):.1f}",
                        flush=True,
                    )
        return True


def learn_and_save(model: BaseAlgorithm, frames: int, path: Path, log: TrialLog) -> Path:
    """Train ``model`` for ``frames`` frames, printing ``log``, and save it at ``path``; returns ``path``."""
    start = time.perf_counter()
    model.learn(frames, callback=log)
    path.parent.mkdir(parents=True, exist_ok=True)
    model.save(path)
    print(f"trained {model.num_timesteps:,} frames in {time.perf_counter() - start:.0f} s; wrote {path}")
    return path


@dataclass(frozen=True)
class SavedModels:
    """An example's models: ``DIR/SEAT.zip`` of ``algorithm``, with DIR (or the .zip) from ``$variable``, else
    ``default`` (the example's default ``--out``); ``name`` (``sb3-sac``) names ``examples/sb3_sac.py``."""

    algorithm: type[BaseAlgorithm]
    name: str
    variable: str
    default: Path

    def path(self, seat: str) -> Path:
        """Where the model of ``seat`` is loaded from: ``$variable`` or the default run folder."""
        given = Path(os.environ.get(self.variable) or self.default)
        return given if given.suffix == ".zip" else given / f"{seat}.zip"

    def policy(self, seat: str = "tilt_x", config: MazeConfig | None = None) -> SB3Seat:
        """The example's ``policy``: the trained model of ``seat`` as a partner; ConfigError if there is none."""
        path = self.path(seat).resolve()
        return SB3Seat(_load(self, path), seat, path, self.name)


@functools.cache
def _load(saved: SavedModels, path: Path) -> BaseAlgorithm:
    if not path.is_file():
        script = f"examples/{saved.name.replace('-', '_')}.py"
        raise ConfigError(f"no model at {path}: train with `python {script} --out DIR` and set "
                          f"{saved.variable}=DIR (default {saved.default})")  # fmt: skip
    return saved.algorithm.load(path, device="cpu")


class SB3Seat(PartnerBase):
    """A saved SB3 model as a coplay partner: the observation scaled as in training, the deterministic action."""

    def __init__(self, model: BaseAlgorithm, seat: str, path: Path, kind: str) -> None:
        self.model, self.seat, self.path, self.kind = model, seat, path, kind
        self.name = f"{kind}:{path}"

    def reset(self, seat: str, *, seed: int | None = None) -> None:
        if seat != self.seat:
            raise ConfigError(f"{self.name} was loaded for {self.seat}, not {seat}")

    def act(self, observation: np.ndarray) -> np.ndarray:
        scaled = (np.asarray(observation, dtype=np.float32) / SCALES).astype(np.float32)
        action, _ = self.model.predict(scaled, deterministic=True)
        return np.clip(np.asarray(action, dtype=np.float32).reshape(1), -1.0, 1.0)

    def describe(self) -> PartnerDescription:
        return {"kind": self.kind, "name": self.name, "seat": self.seat, "path": str(self.path)}


def command_line(
    train: Callable[[int, Path, str, str, int], Path], doc: str, frames: int, default_out: Path, argv: list[str] | None
) -> Path:
    """The example's ``main``: ``train(frames, out, seat, partner, seed)`` as ``argv`` (or ``sys.argv``) gives
    them, with the first paragraph of ``doc`` as the description."""
    parser = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=frames, help="frames to train (default %(default)s)")
    parser.add_argument("--out", type=Path, default=default_out, help="folder for SEAT.zip (default %(default)s)")
    parser.add_argument("--seat", choices=("tilt_x", "tilt_y"), default="tilt_x")
    parser.add_argument("--partner", default="scripted:expert", help="the other seat's partner spec")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    return train(args.frames, args.out, args.seat, args.partner, args.seed)
