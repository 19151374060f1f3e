"""Stable-Baselines3's PPO in one seat of ``coplay.SingleSeatEnv``, next to a scripted partner.

The agent learns ``tilt_x`` (theta, the robot's seat in the paper) next to ``scripted:expert`` in ``tilt_y``,
on 4 copies of the env stepped together (SB3's ``DummyVecEnv``). It sees the observation divided by coplay's
fixed scales (``trainers.networks.observation_scales``, which put each of the 8 numbers in about [-1, 1])
and the reward times 0.1. The networks are SB3's default for PPO, 2 x 64 tanh units.

Train (the full setting is the default; it writes ``DIR/SEAT.zip``):

    python examples/sb3_ppo.py --out runs/sb3-ppo
    python examples/sb3_ppo.py --frames 256 --out /tmp/sb3-ppo       # the reduced run of the tests

Evaluate with ``coplay evaluate``: ``policy`` is a factory that loads the model of the seat it is asked to
fill, ``DIR/SEAT.zip``, with DIR taken from ``$COPLAY_SB3_PPO_MODEL`` (a run folder, or the .zip itself),
else ``runs/sb3-ppo`` (the default ``--out``) under the working folder. It acts with the policy's mean
action, clipped to [-1, 1].

    coplay evaluate examples/sb3_ppo.py:policy --seat tilt_x
    COPLAY_SB3_PPO_MODEL=/tmp/sb3-ppo coplay evaluate examples/sb3_ppo.py:policy --seat tilt_x --trials 2
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path

import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

# `coplay evaluate examples/sb3_ppo.py:policy` loads this file by its path, which puts no folder on sys.path
# (examples/ is no package), unlike `python examples/sb3_ppo.py`: put this file's folder there either way, so
# that the code it shares with sb3_sac.py imports as sb3_common.
sys.path.insert(0, str(Path(__file__).resolve().parent))
from sb3_common import SCALES as SCALES  # re-exported: the observation scales the model was trained with
from sb3_common import SavedModels, TrialLog, command_line, learn_and_save, make_env

FRAMES = 300_000  # the full run
ENVS = 4
STEPS_PER_ENV = 512  # frames per env between updates: 2,048 per update
MODEL_VARIABLE = "COPLAY_SB3_PPO_MODEL"
DEFAULT_OUT = Path("runs/sb3-ppo")
MODELS = SavedModels(PPO, "sb3-ppo", MODEL_VARIABLE, DEFAULT_OUT)


def train(frames: int, out: Path, seat: str = "tilt_x", partner: str = "scripted:expert", seed: int = 0) -> Path:
    """Train PPO in ``seat`` for ``frames`` frames next to ``partner``; returns the saved model's path."""
    torch.set_num_threads(1)
    steps = max(16, min(STEPS_PER_ENV, frames // ENVS))  # a reduced run still makes a full update
    envs = DummyVecEnv([functools.partial(make_env, seat, partner) for _ in range(ENVS)])
    model = PPO(
        "MlpPolicy",
        envs,
        learning_rate=3e-4,
        n_steps=steps,
        batch_size=min(64, steps * ENVS),
        n_epochs=10,
        gamma=0.99,
        gae_lambda=0.95,
        clip_range=0.2,
        seed=seed,
        device="cpu",
    )
    return learn_and_save(model, frames, out / f"{seat}.zip", TrialLog(every=100, width=5))


policy = MODELS.policy  # policy(seat, config), the factory `coplay evaluate` calls: the seat's model


def main(argv: list[str] | None = None) -> Path:
    return command_line(train, __doc__, FRAMES, DEFAULT_OUT, argv)


if __name__ == "__main__":
    main()
