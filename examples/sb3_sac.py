"""Stable-Baselines3's SAC in one seat of ``coplay.SingleSeatEnv``, next to a scripted partner.

The agent learns ``tilt_x`` (theta, the robot's seat in the paper) next to ``scripted:expert`` in ``tilt_y``.
It sees the observation divided by coplay's fixed scales (``trainers.networks.observation_scales``, which put
each of the 8 numbers in about [-1, 1]) and the reward times 0.1, as coplay's own SAC does. The networks are
2 x 64 tanh units; SB3 takes one gradient step per frame.

Train (the full setting is the default; it writes ``DIR/SEAT.zip``):

    python examples/sb3_sac.py --out runs/sb3-sac
    python examples/sb3_sac.py --frames 300 --out /tmp/sb3-sac       # the reduced run of the tests

Evaluate with ``coplay evaluate``: ``policy`` is a factory that loads the model of the seat it is asked to
fill, ``DIR/SEAT.zip``, with DIR taken from ``$COPLAY_SB3_SAC_MODEL`` (a run folder, or the .zip itself),
else ``runs/sb3-sac`` (the default ``--out``) under the working folder. It acts with SAC's mean action.

    coplay evaluate examples/sb3_sac.py:policy --seat tilt_x
    COPLAY_SB3_SAC_MODEL=/tmp/sb3-sac coplay evaluate examples/sb3_sac.py:policy --seat tilt_x --trials 2
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch
from stable_baselines3 import SAC

# `coplay evaluate examples/sb3_sac.py:policy` loads this file by its path, which puts no folder on sys.path
# (examples/ is no package), unlike `python examples/sb3_sac.py`: put this file's folder there either way, so
# that the code it shares with sb3_ppo.py imports as sb3_common.
sys.path.insert(0, str(Path(__file__).resolve().parent))
from sb3_common import SCALES as SCALES  # re-exported: the observation scales the model was trained with
from sb3_common import SavedModels, TrialLog, command_line, learn_and_save, make_env

FRAMES = 30_000  # the full run
MODEL_VARIABLE = "COPLAY_SB3_SAC_MODEL"
DEFAULT_OUT = Path("runs/sb3-sac")
MODELS = SavedModels(SAC, "sb3-sac", MODEL_VARIABLE, DEFAULT_OUT)


def train(frames: int, out: Path, seat: str = "tilt_x", partner: str = "scripted:expert", seed: int = 0) -> Path:
    """Train SAC in ``seat`` for ``frames`` frames next to ``partner``; returns the saved model's path."""
    torch.set_num_threads(1)
    model = SAC(
        "MlpPolicy",
        make_env(seat, partner),  # SB3 seeds it with seed
        learning_rate=1e-3,
        buffer_size=frames,
        learning_starts=min(1_000, frames // 4),
        batch_size=128,
        gamma=0.99,
        train_freq=1,
        gradient_steps=1,
        target_entropy=-1.0,
        policy_kwargs={"net_arch": [64, 64], "activation_fn": torch.nn.Tanh},
        seed=seed,
        device="cpu",
    )
    return learn_and_save(model, frames, out / f"{seat}.zip", TrialLog(every=20))


policy = MODELS.policy  # policy(seat, config), the factory `coplay evaluate` calls: the seat's model


def main(argv: list[str] | None = None) -> Path:
    return command_line(train, __doc__, FRAMES, DEFAULT_OUT, argv)


if __name__ == "__main__":
    main()
