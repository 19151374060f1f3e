"""SACConfig: every hyperparameter of the learner in one place (defaults: ``docs/spec.md#the-learner``)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from coplay.core.errors import ConfigError
from partners.agent_file import ActorShape

VERSIONS = ("v1", "v2")

# The named learners: each the SACConfig fields it sets over the defaults (docs/training.md#the-learners).
# "paper" is the paper's SAC v1, exactly as the reproduction has always run it. "robust" is the candidate that
# passed every tuning run in docs/training.md#the-learners: SAC v2 (Polyak target Q networks, no V, so no
# V-Q-alpha swing) with 64 units a layer in every network.
LEARNERS: dict[str, Mapping[str, Any]] = {
    "paper": {},
    "robust": {"version": "v2", "hidden": 64},
}


@dataclass(frozen=True)
class SACConfig:
    """The learner's hyperparameters. The defaults are the paper's and the authors' code's
    (``docs/spec.md#the-learner``), with the code's bugs fixed (``docs/spec.md#choice-learner``).

    Each field's line below says what it is, its unit or range, and where its default comes from.

    Raises:
        ConfigError: an unknown learner or version, or a field out of its range.
    """

    learner: str = "paper"
    """the named learner these settings were built from (``LEARNERS``): "paper" or "robust". A label kept with
    every agent; the fields below are what the learner is."""
    version: str = "v1"
    """SAC's variant, "v1" or "v2". "v1" (the paper's, III-B): a separate state-value network V, whose target uses
    the current Q networks, and a Q target from a Polyak target of V. "v2" drops V and bootstraps from target Q
    networks."""
    hidden: int = ActorShape.hidden
    """units in each hidden layer of every network (actor, Q, V), > 0; 32 (paper, III-B, and the authors' code)."""
    layers: int = ActorShape.layers
    """hidden layers of every network, tanh, > 0; 2 (paper, III-B, and the authors' code)."""
    lr: float = 1e-3
    """Adam's learning rate for the actor, the critics, V and the entropy weight alpha, > 0; 1e-3 (authors' code)."""
    batch_size: int = 128
    """transitions in each gradient update's batch, > 0; 128 (authors' code)."""
    gamma: float = 0.99
    """discount per control frame (200 ms), in [0, 1]; 0.99 (authors' code)."""
    polyak: float = 0.995
    """the target networks' Polyak weight (target = polyak x target + (1 - polyak) x online, i.e. tau = 0.005), in
    [0, 1); 0.995 (authors' code)."""
    target_entropy: float = -1.0
    """the entropy the automatic alpha tuning aims for (nats); -dim(action) = -1 for the 1-D action. The authors'
    code has -2, a bug (docs/spec.md#choice-learner)."""
    alpha_init: float = 1.0
    """the entropy weight alpha before any tuning, > 0; 1.0, TorchRL's default (the paper does not give one)."""
    alpha_min: float = 0.0
    """a floor under alpha, in [0, alpha_init); 0 (the paper's): none. Entropy tuning lowers alpha for as long as
    the policy's entropy is above its target, and a run that has not reached the goal has nothing but a critic
    fitted to -1 everywhere to follow: with alpha near 0 the actor's mean drifts wherever that critic's slopes
    point, and an agent whose mean is off centre stops finding the goal (docs/training.md#why-runs-fail). Above
    the floor the entropy bonus still outweighs slopes that carry no information. Applied as TorchRL's
    ``SACLoss(min_alpha=...)`` is: log alpha is clamped before every update uses it."""
    log_std_min: float = ActorShape.log_std_min
    """the actor's log standard deviation is clamped from below to this; -20 (authors' code)."""
    log_std_max: float = ActorShape.log_std_max
    """... and from above to this, > log_std_min; 2 (authors' code)."""
    reward_scale: float = 1.0
    """multiplies every reward the learner stores; 1 (the paper says nothing of it). 0.1 made SAC robust next to a noisy
    partner (docs/spec.md#physics-facts); the study config sets it (docs/spec.md#choice-learner)."""
    buffer_size: int = 0
    """the replay buffer's capacity in transitions, >= 0; 0 keeps every one. Protocols set it: co-learning keeps the
    last 5 trials, 1,000 transitions (docs/spec.md#item-4)."""
    twin_q_full_batch: bool = True
    """True gives each of the two Q networks the whole batch, as the paper's code does; False, TorchRL's SAC v1 split
    of the batch between them (docs/spec.md#choice-learner)."""
    reset_offline: bool = False
    """True starts every offline step of a protocol from fresh networks: actor, critics, targets, alpha and Adam
    drawn anew from the learner's own generator, the buffer kept (the primacy bias's remedy, Nikishin et al.
    2022: a network fitted to the first few trials stops adapting to the many that follow). False: the paper's
    learner, which goes on from where it was."""
    critic_norm: bool = False
    """True puts layer normalisation (``torch.nn.LayerNorm``, learnt scale and shift) after every hidden layer of
    the critics (Q and V), before its tanh, as DroQ and the high update-to-data learners after it do; the actor
    stays the paper's. False: the paper's critics."""
    compile: bool = False
    """run each update as one ``torch.compile`` graph (``trainers.fast_update``): 15 to 45 s of warm-up once per
    process and config, then about 6 times the eager updates per second. Off by default: the warm-up stalls a
    session's first rest (``coplay.lab.session``)."""

    def __post_init__(self) -> None:
        if self.learner not in LEARNERS:
            raise ConfigError(f"SACConfig.learner must be one of {sorted(LEARNERS)}, got {self.learner!r}")
        if self.version not in VERSIONS:
            raise ConfigError(f"SACConfig.version must be one of {VERSIONS}, got {self.version!r}")
        positive = {"hidden": self.hidden, "layers": self.layers, "lr": self.lr, "batch_size": self.batch_size}
        bad = {k: v for k, v in positive.items() if not v > 0}
        if bad:
            raise ConfigError(f"SACConfig: these must be > 0: {bad}")
        if not 0.0 <= self.gamma <= 1.0 or not 0.0 <= self.polyak < 1.0:
            raise ConfigError(
                f"SACConfig: gamma must be in [0, 1] and polyak in [0, 1), got {self.gamma}, {self.polyak}"
            )
        if self.buffer_size < 0:
            raise ConfigError(f"SACConfig.buffer_size must be >= 0 (0 keeps every transition), got {self.buffer_size}")
        if not (math.isfinite(self.alpha_min) and 0.0 <= self.alpha_min < self.alpha_init):
            raise ConfigError(
                f"SACConfig.alpha_min must be in [0, alpha_init = {self.alpha_init}), got {self.alpha_min}"
            )
        if not self.log_std_min < self.log_std_max:
            raise ConfigError("SACConfig: log_std_min must be below log_std_max")

    def replace(self, **changes: Any) -> SACConfig:
        """A copy with the fields in ``changes`` set; ConfigError for a value out of its range."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Every field by its name, as plain data (what an agent file saves as ``sac_config``)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> SACConfig:
        """The config of ``values`` (any of the fields; the rest take their defaults).

        Args:
            values: fields by name, as ``to_dict`` gives them.

        Returns:
            The ``SACConfig``.

        Raises:
            ConfigError: a name that is not a field (the message lists them), or a value out of its range.
        """
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(f"unknown SAC hyperparameter(s) {unknown}; known: {sorted(known)}")
        return cls(**values)


def named_config(learner: str, *settings: Mapping[str, Any]) -> SACConfig:
    """The ``learner``'s configuration (``LEARNERS``) with ``settings`` over it, later ones winning.

    What a run's learner is: the named learner, then the protocol's [sac] table, then the command line's
    options. A ``learner`` key in ``settings`` is refused (name the learner here).

    Args:
        learner: a name of ``LEARNERS`` (``"paper"``, ``"robust"``).
        *settings: ``SACConfig`` fields to set over it, each a mapping; a later one wins.

    Returns:
        The ``SACConfig``.

    Raises:
        ConfigError: an unknown learner, a ``learner`` key in ``settings``, or a field ``SACConfig`` refuses.
    """
    if learner not in LEARNERS:
        raise ConfigError(f"unknown learner {learner!r}; the learners are {sorted(LEARNERS)}")
    merged: dict[str, Any] = dict(LEARNERS[learner])
    for layer in settings:
        if "learner" in layer:
            raise ConfigError("name the learner with --learner (or a protocol's `learner = ...`), not in [sac]")
        merged.update(layer)
    return SACConfig.from_dict({**merged, "learner": learner})
