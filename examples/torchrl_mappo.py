"""Multi-agent PPO with TorchRL: both seats of the maze learn together, from scratch.

The env is TorchRL's stock ``PettingZooWrapper`` around ``coplay.parallel_env()``, with both seats in one
group: ``("agents", "observation")`` is [2, 8] (row 0 ``tilt_x``, row 1 ``tilt_y``), the action [2, 1], and
each seat's reward, done and infos sit in the same rows. That grouping is why this example takes the plain
wrapper rather than coplay's ``trainers.torchrl_env()``, which makes one group per seat for its SAC
partners: TorchRL's ``MultiAgentMLP`` runs every agent of one group in one module, with a parameter set per
agent (``share_params=False``), which is what two seats that drive different axes need.

- **Policy**: a ``MultiAgentMLP`` (2 x 64 tanh, one set of weights per seat, each seat acting on its own
  observation) giving the loc and scale of a ``TanhNormal`` in [-1, 1]. The observation is divided by
  coplay's fixed scales (``trainers.networks.observation_scales``) inside the network, so the saved policy
  carries them.
- **Critic** (``--critic``): ``shared`` (the default, MAPPO) is one centralised ``MultiAgentMLP`` critic on
  both seats' observations, with one set of weights, so both seats get the same value for their shared
  reward; ``independent`` (IPPO) gives each seat a critic of its own on its own observation. Both seats
  observe the whole state, so the centralised critic sees no more than each seat does; what it shares is
  the value estimate.
- **Loss**: TorchRL's ``ClipPPOLoss`` with GAE (gamma 0.99, lambda 0.95) on the per-seat rewards times 0.1;
  a trial cut at 200 frames is truncated, not terminal, so GAE bootstraps its value. 4 mazes run side by
  side in TorchRL's ``SerialEnv``.

Trained only with each other, the two seats learn a convention of their own: the full run plays itself at
100%, but each seat fails next to most of the held-out partners of ``coplay evaluate`` (docs/examples.md).

Train (the full setting is the default; it writes ``DIR/policy.pt``):

    python examples/torchrl_mappo.py --out runs/torchrl-mappo
    python examples/torchrl_mappo.py --critic independent --out runs/torchrl-ippo
    python examples/torchrl_mappo.py --frames 400 --out /tmp/mappo       # the reduced run of the tests

Evaluate one seat with ``coplay evaluate``: ``policy`` is a factory that loads ``DIR/policy.pt``, with DIR
taken from ``$COPLAY_MAPPO_MODEL`` (a run folder, or the .pt itself), else ``runs/torchrl-mappo`` (the
default ``--out``) under the working folder, and plays the seat it is asked to fill with that seat's
deterministic action, tanh(loc), clipped to [-1, 1].

    coplay evaluate examples/torchrl_mappo.py:policy --seat tilt_x
    COPLAY_MAPPO_MODEL=/tmp/mappo coplay evaluate examples/torchrl_mappo.py:policy --seat tilt_y --trials 2
"""

from __future__ import annotations

import argparse
import functools
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import EnvBase, SerialEnv
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.utils import MarlGroupMapType
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal
from torchrl.objectives import ClipPPOLoss, ValueEstimators

import coplay
from coplay.core.errors import ConfigError
from coplay.play.partner import PartnerBase, PartnerDescription
from trainers.networks import observation_scales

SEATS = ("tilt_x", "tilt_y")
GROUP = "agents"
FRAMES = 150_000  # the full run
ENVS = 4  # mazes stepped side by side (TorchRL's SerialEnv), so the policy acts for 4 at once
FRAMES_PER_BATCH = 2_000  # at least ten trials between updates
EPOCHS, MINIBATCH = 4, 500
HIDDEN = 64
REWARD_SCALE = 0.1
MODEL_VARIABLE = "COPLAY_MAPPO_MODEL"
DEFAULT_OUT = Path("runs/torchrl-mappo")
FILE = "policy.pt"
FORMAT = "coplay-example-mappo"


class Scale(nn.Module):
    """Divides the observation by fixed scales, kept as a buffer so they are saved with the network."""

    scales: torch.Tensor

    def __init__(self, scales: Any) -> None:
        super().__init__()
        self.register_buffer("scales", torch.as_tensor(np.asarray(scales, dtype=np.float32)))

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return observation / self.scales


def make_env() -> PettingZooWrapper:
    """The maze under TorchRL's stock wrapper, both seats in the group ``"agents"``."""
    group = MarlGroupMapType.ALL_IN_ONE_GROUP  # {"agents": ["tilt_x", "tilt_y"]}
    return PettingZooWrapper(coplay.parallel_env(), group_map=group, categorical_actions=False)


def policy_network(hidden: int = HIDDEN, scales: Any = None) -> nn.Sequential:
    """Observations [..., 2, 8] to each seat's TanhNormal loc and scale, [..., 2, 1] each."""
    scales = observation_scales(coplay.MazeConfig()) if scales is None else scales
    mlp = MultiAgentMLP(
        n_agent_inputs=8, n_agent_outputs=2, n_agents=len(SEATS), centralized=False, share_params=False,
        depth=2, num_cells=hidden, activation_class=nn.Tanh,
    )  # fmt: skip
    return nn.Sequential(Scale(scales), mlp, NormalParamExtractor())


def critic_network(shared: bool, hidden: int = HIDDEN) -> nn.Sequential:
    """Observations [..., 2, 8] to each seat's value [..., 2, 1]: one centralised critic, or one per seat."""
    mlp = MultiAgentMLP(
        n_agent_inputs=8, n_agent_outputs=1, n_agents=len(SEATS), centralized=shared, share_params=shared,
        depth=2, num_cells=hidden, activation_class=nn.Tanh,
    )  # fmt: skip
    return nn.Sequential(Scale(observation_scales(coplay.MazeConfig())), mlp)


def make_actor(env: EnvBase, network: nn.Module) -> ProbabilisticActor:
    module = TensorDictModule(network, in_keys=[(GROUP, "observation")], out_keys=[(GROUP, "loc"), (GROUP, "scale")])
    return ProbabilisticActor(
        module,
        spec=env.full_action_spec[GROUP, "action"],
        in_keys=[(GROUP, "loc"), (GROUP, "scale")],
        out_keys=[(GROUP, "action")],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0},
        return_log_prob=True,
        log_prob_key=(GROUP, "action_log_prob"),
    )


def train(frames: int, out: Path, critic: str = "shared", seed: int = 0) -> Path:
    """Train both seats for ``frames`` frames; returns the saved policy's path."""
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    env = SerialEnv(ENVS, make_env)
    env.set_seed(seed)
    network = policy_network()
    actor = make_actor(env, network)
    value = TensorDictModule(
        critic_network(critic == "shared"), in_keys=[(GROUP, "observation")], out_keys=[(GROUP, "state_value")]
    )
    batch = min(FRAMES_PER_BATCH, frames)
    # The policy needs no env transform, so none is appended (TorchRL 0.15 would look for some by default).
    collector = Collector(
        env, actor, frames_per_batch=batch, total_frames=frames, auto_register_policy_transforms=False
    )
    buffer = ReplayBuffer(
        storage=LazyTensorStorage(batch), sampler=SamplerWithoutReplacement(), batch_size=min(MINIBATCH, batch)
    )
    loss = ClipPPOLoss(
        actor_network=actor, critic_network=value, clip_epsilon=0.2, entropy_coeff=1e-3, normalize_advantage=False
    )
    # Every key is the group's: each seat has its own reward, done and log-probability row.
    loss.set_keys(
        reward=(GROUP, "reward"), action=(GROUP, "action"), sample_log_prob=(GROUP, "action_log_prob"),
        value=(GROUP, "state_value"), done=(GROUP, "done"), terminated=(GROUP, "terminated"),
    )  # fmt: skip
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    optimiser = torch.optim.Adam(loss.parameters(), lr=3e-4)
    start, seen = time.perf_counter(), 0
    successes: list[bool] = []
    scores: list[int] = []
    for data in collector:  # [ENVS, frames per env]: time is the last dimension, as GAE wants it
        seen += data.numel()
        ended = data["next", "done"].reshape(-1)  # row 0 of the infos is tilt_x's; both seats' agree
        successes += data["next", GROUP, "info", "success"][..., 0].reshape(-1)[ended].bool().tolist()
        scores += data["next", GROUP, "info", "score"][..., 0].reshape(-1)[ended].int().tolist()
        data["next", GROUP, "reward"] = data["next", GROUP, "reward"] * REWARD_SCALE
        with torch.no_grad():
            loss.value_estimator(
                data, params=loss.critic_network_params, target_params=loss.target_critic_network_params
            )
        buffer.extend(data.reshape(-1))
        for _ in range(EPOCHS):
            for _ in range(max(1, batch // buffer.batch_size)):
                parts = loss(buffer.sample())
                total = parts["loss_objective"] + parts["loss_critic"] + parts["loss_entropy"]
                optimiser.zero_grad()
                total.backward()
                nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
                optimiser.step()
        collector.update_policy_weights_()
        recent_success, recent_score = np.mean(successes[-20:] or [False]), np.mean(scores[-20:] or [0])
        print(f"frames {seen:>7,}  trials {len(scores):>4}  last 20: success {recent_success:.0%}, "
              f"mean score {recent_score:.1f}", flush=True)  # fmt: skip
    collector.shutdown()
    out.mkdir(parents=True, exist_ok=True)
    path = out / FILE
    saved = {"format": FORMAT, "seats": list(SEATS), "hidden": HIDDEN, "critic": critic, "frames": seen}
    torch.save({**saved, "policy": network.state_dict()}, path)
    print(f"trained {seen:,} frames in {time.perf_counter() - start:.0f} s; wrote {path}")
    return path


def model_path() -> Path:
    """Where ``policy`` loads from: ``$COPLAY_MAPPO_MODEL`` (a folder or the .pt) or the default run folder."""
    given = Path(os.environ.get(MODEL_VARIABLE) or DEFAULT_OUT)
    return given if given.suffix == ".pt" else given / FILE


@functools.cache
def _load(path: Path) -> nn.Sequential:
    if not path.is_file():
        raise ConfigError(f"no policy at {path}: train with `python examples/torchrl_mappo.py --out DIR` "
                          f"and set {MODEL_VARIABLE}=DIR (default {DEFAULT_OUT})")  # fmt: skip
    saved = torch.load(path, weights_only=True)
    if not isinstance(saved, dict) or saved.get("format") != FORMAT:
        raise ConfigError(f"{path} is not a policy saved by examples/torchrl_mappo.py")
    network = policy_network(saved["hidden"])
    network.load_state_dict(saved["policy"])  # the scales too: they are a buffer of the network
    return network.eval()


class MAPPOSeat(PartnerBase):
    """One seat of a saved MAPPO policy as a coplay partner, acting with tanh(loc), its deterministic action."""

    def __init__(self, network: nn.Module, seat: str, path: Path) -> None:
        self.network, self.seat, self.path = network, seat, path
        self.name, self.row = f"torchrl-mappo:{path}:{seat}", SEATS.index(seat)

    def reset(self, seat: str, *, seed: int | None = None) -> None:
        if seat != self.seat:
            raise ConfigError(f"{self.name} was loaded for {self.seat}, not {seat}")

    def act(self, observation: np.ndarray) -> np.ndarray:
        # Each seat's weights see only its own row, so giving the observation to both rows is exact.
        obs = torch.as_tensor(np.asarray(observation, dtype=np.float32)).expand(len(SEATS), 8)
        with torch.no_grad():
            loc, _ = self.network(obs)
        return np.clip(torch.tanh(loc[self.row]).numpy().astype(np.float32), -1.0, 1.0)

    def describe(self) -> PartnerDescription:
        return {"kind": "torchrl-mappo", "name": self.name, "seat": self.seat, "path": str(self.path)}


def policy(seat: str = "tilt_x", config: coplay.MazeConfig | None = None) -> MAPPOSeat:
    """The factory ``coplay evaluate examples/torchrl_mappo.py:policy`` calls: the trained policy of ``seat``."""
    path = model_path().resolve()
    return MAPPOSeat(_load(path), seat, path)


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=FRAMES, help="frames to train (default %(default)s)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="folder for policy.pt (default %(default)s)")
    parser.add_argument("--critic", choices=("shared", "independent"), default="shared",
                        help="one centralised critic for both seats (MAPPO) or one per seat (IPPO)")  # fmt: skip
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    return train(args.frames, args.out, args.critic, args.seed)


if __name__ == "__main__":
    main()
