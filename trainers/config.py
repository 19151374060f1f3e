"""SACConfig: every hyperparameter of the learner in one place (defaults: SPEC, "The learner")."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

VERSIONS = ("v1", "v2")


@dataclass(frozen=True)
class SACConfig:
    """The learner's hyperparameters. The defaults are the authors' (SPEC), with their bugs fixed.

    ``version`` "v1" is SAC with a separate state-value network as in the
    paper (its V target uses the current Q networks, its Q target a Polyak
    target of V); "v2" drops V and bootstraps from target Q networks.
    ``reward_scale`` multiplies every reward the learner stores (0.1 made SAC
    robust next to a noisy partner, see SPEC "Physics facts").
    ``buffer_size`` is in transitions; 0 keeps every transition.
    ``twin_q_full_batch``: TorchRL's SAC v1 splits the batch between its two Q
    networks; True gives each Q the whole batch, as the paper's code does.
    ``compile`` runs each update as one ``torch.compile`` graph
    (``trainers.fast_update``): 15 to 45 s of warm-up once per process and
    config, then about 6 times the eager updates per second.
    """

    version: str = "v1"
    hidden: int = 32
    layers: int = 2
    lr: float = 1e-3
    batch_size: int = 128
    gamma: float = 0.99
    polyak: float = 0.995
    target_entropy: float = -1.0
    alpha_init: float = 1.0
    log_std_min: float = -20.0
    log_std_max: float = 2.0
    reward_scale: float = 1.0
    buffer_size: int = 0
    twin_q_full_batch: bool = True
    compile: bool = False

    def __post_init__(self) -> None:
        if self.version not in VERSIONS:
            raise ValueError(f"SACConfig.version must be one of {VERSIONS}, got {self.version!r}")
        positive = {"hidden": self.hidden, "layers": self.layers, "lr": self.lr, "batch_size": self.batch_size}
        bad = {k: v for k, v in positive.items() if not v > 0}
        if bad:
            raise ValueError(f"SACConfig: these must be > 0: {bad}")
        if not 0.0 <= self.gamma <= 1.0 or not 0.0 <= self.polyak < 1.0:
            raise ValueError(
                f"SACConfig: gamma must be in [0, 1] and polyak in [0, 1), got {self.gamma}, {self.polyak}"
            )
        if self.buffer_size < 0:
            raise ValueError(f"SACConfig.buffer_size must be >= 0 (0 keeps every transition), got {self.buffer_size}")
        if not self.log_std_min < self.log_std_max:
            raise ValueError("SACConfig: log_std_min must be below log_std_max")

    def replace(self, **changes: Any) -> SACConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> SACConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown SAC hyperparameter(s) {unknown}; known: {sorted(known)}")
        return cls(**values)
