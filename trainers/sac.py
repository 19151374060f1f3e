"""SACTrainer: a SAC learner in one seat, and a ``partners.Partner`` like any other.

It acts with a policy frozen for the whole trial (sampled actions while
training, the mean in tests) and learns from ``observe``: the trial's
transitions go into its buffer when the trial ends, followed by that trial's
gradient updates (``updates_per_frame`` per frame played plus
``updates_per_trial``). So the same object learns in simulation, next to a
scripted persona, or in a lab session next to a person.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, TypedDict, cast

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from coplay.core.config import MazeConfig
from coplay.env import check_seat
from coplay.play.partner import PartnerBase, PartnerDescription, Transition, check_observation
from trainers import torch_internals
from trainers.config import SACConfig
from trainers.learner import SACLearner
from trainers.networks import OBSERVATION_SIZE, observation_scales


class Sample(TypedDict):
    """What the learner keeps of a transition (a ``Transition`` is one; so is a step of a TorchRL rollout)."""

    observation: np.ndarray
    action: np.ndarray
    reward: float
    next_observation: np.ndarray
    terminated: bool
    truncated: bool


@dataclass(frozen=True)
class Deferred:
    """What a deferred ``SACTrainer`` queued between two meetings of ``run_lockstep``."""

    batches: list[TensorDict]  # each trial's transitions, in order (already in the trainer's own buffer too)
    reset: bool  # an offline step asked for fresh networks
    updates: int  # updates asked for


class SACTrainer(PartnerBase):
    """SAC for ``seat`` (hyperparameters in ``config``); ``training`` False freezes it and acts with the mean.

    A trainer is a partner: put it in a seat of ``coplay.play.run_trials`` (or a ``ProtocolRun``) and it learns from
    the trials it plays, its updates run between trials (``updates_per_trial``, ``updates_per_frame``).

    Args:
        config: the learner's hyperparameters (default ``SACConfig()``, the paper's learner).
        seat: the seat it learns, ``"tilt_x"`` or ``"tilt_y"``.
        maze: the maze it plays (its observation scales follow the maze's bounds); default ``MazeConfig()``.
        name: how recordings and messages name it.

    Raises:
        ConfigError: an unknown seat.
    """

    def __init__(
        self,
        config: SACConfig | None = None,
        *,
        seat: str = "tilt_x",
        maze: MazeConfig | None = None,
        name: str = "sac",
    ) -> None:
        self.config = config or SACConfig()
        self.seat = check_seat(seat)
        self.name = name
        self.maze = maze or MazeConfig()
        self.scales = observation_scales(self.maze)
        self.learner = SACLearner(self.config)
        self.training = True
        self.updates_per_frame = 0
        self.updates_per_trial = 0
        self.frames_seen = 0
        self.trials_seen = 0
        self._pending: list[Sample] = []
        self.last_losses: dict[str, float] = {}
        # Set by trainers.runner.run_lockstep: updates are queued (with the transitions they follow) for a
        # trainers.population.PopulationLearner to run, instead of run here.
        self.deferred = False
        self.pending_updates = 0
        self.pending_batches: list[TensorDict] = []
        self.pending_reset = False

    # -- the Partner protocol -------------------------------------------------------------------
    def reset(self, seat: str, *, seed: int | None = None) -> None:
        """Start a trial in ``seat``, dropping any transitions of an unfinished one; ``seed`` is not used.

        Raises:
            ValueError: a seat other than the one it learns.
        """
        if seat != self.seat:
            raise ValueError(f"{self.name} learned the {self.seat} seat; it cannot fill {seat!r}")
        self._pending = []

    def act(self, observation: np.ndarray) -> np.ndarray:
        """The action [1] (float32, in [-1, 1]) for a raw observation [8]: sampled while ``training``, else the
        mean, tanh(loc). The policy changes only between trials (``end_trial``).

        Raises:
            ValueError: an observation that is not 8 finite numbers.
        """
        obs = check_observation(observation, self.name) / self.scales
        action = self.learner.act(torch.from_numpy(obs), deterministic=not self.training)
        return action.numpy().astype(np.float32)

    def observe(self, transition: Transition) -> None:
        """Keep ``transition`` for the trial's end (nothing while not ``training``); a terminated or truncated
        one ends the trial (``end_trial``)."""
        self._take(transition)

    def _take(self, sample: Sample) -> None:
        if not self.training:
            return
        self._pending.append(sample)
        if sample["terminated"] or sample["truncated"]:
            self.end_trial()

    def describe(self) -> PartnerDescription:
        return {
            "kind": "sac",
            "name": self.name,
            "seat": self.seat,
            "config": self.config.to_dict(),
            "updates": self.learner.updates,
            "transitions": len(self.learner),
        }

    # -- learning -------------------------------------------------------------------------------
    def end_trial(self) -> None:
        """Store the trial's transitions, then run its updates (the policy only changes between trials)."""
        frames = len(self._pending)
        if frames:
            batch = self._batch(self._pending)
            self.learner.add(batch)
            if self.deferred:
                self.pending_batches.append(batch)
            self.frames_seen += frames
            self.trials_seen += 1
        self._pending = []
        n = self.updates_per_frame * frames + (self.updates_per_trial if frames else 0)
        if n:
            self.update(n)

    def add_rollout(self, rollout: TensorDictBase) -> None:
        """Learn from a TorchRL rollout of ``trainers.torchrl_env`` as from ``observe``: this seat's group only.

        Args:
            rollout: a rollout of ``trainers.torchrl_env`` (any batch shape); the seat's ``observation`` and
                ``action``, and under ``next`` its ``reward``, ``observation``, ``terminated`` and ``truncated``,
                are read, step by step in order, and each step that ends a trial runs ``end_trial``.
        """
        s = self.seat
        flat = {
            "observation": rollout.get((s, "observation")).reshape(-1, OBSERVATION_SIZE),
            "action": rollout.get((s, "action")).reshape(-1, 1),
            "reward": rollout.get(("next", s, "reward")).reshape(-1),
            "next_observation": rollout.get(("next", s, "observation")).reshape(-1, OBSERVATION_SIZE),
            "terminated": rollout.get(("next", s, "terminated")).reshape(-1),
            "truncated": rollout.get(("next", s, "truncated")).reshape(-1),
        }
        for t in range(len(flat["reward"])):
            self._take(cast(Sample, {key: value[t].numpy() for key, value in flat.items()}))

    def update(self, n: int) -> dict[str, float]:
        """``n`` updates on the whole buffer (queued, and ``{}`` returned, while ``deferred``).

        Args:
            n: the number of gradient updates; none for n <= 0.

        Returns:
            The last update's losses and numbers (``loss_actor``, ``loss_qvalue``, ``loss_alpha``, ``loss_value``
                for SAC v1, ``alpha``, ``entropy``), also kept in ``last_losses``; ``{}`` when none ran (n <= 0, an
                empty buffer, or ``deferred``).
        """
        if self.deferred:
            self.pending_updates += max(0, n)
            return {}
        losses = self.learner.update(n)
        if losses:
            self.last_losses = losses
        return losses

    def take_deferred(self) -> Deferred:
        """What was queued while ``deferred`` (the trials' transitions, a network reset, the update count), taken:
        the queue is empty afterwards. ``trainers.runner.run_lockstep`` runs it in a population learner."""
        taken = Deferred(self.pending_batches, self.pending_reset, self.pending_updates)
        self.pending_batches, self.pending_reset, self.pending_updates = [], False, 0
        return taken

    def deferred_done(self, losses: dict[str, float]) -> None:
        """The queued updates ran elsewhere (the population learner wrote the weights back): their losses.

        Args:
            losses: the last of those updates' losses, kept in ``last_losses`` unless empty.
        """
        if losses:
            self.last_losses = losses

    def reset_networks(self) -> None:
        """Start the networks afresh (``SACLearner.reset``), keeping the buffer; queued while ``deferred``."""
        if self.deferred:
            self.pending_reset = True
        else:
            self.learner.reset()

    def _batch(self, transitions: list[Sample]) -> TensorDict:
        def column(key: Literal["observation", "action", "next_observation"]) -> np.ndarray:
            return np.stack([np.asarray(t[key], dtype=np.float32) for t in transitions])

        n = len(transitions)
        terminated = torch.tensor([bool(t["terminated"]) for t in transitions]).reshape(n, 1)
        truncated = torch.tensor([bool(t["truncated"]) for t in transitions]).reshape(n, 1)
        reward = torch.tensor([float(t["reward"]) for t in transitions], dtype=torch.float32).reshape(n, 1)
        return TensorDict(
            {
                "observation": torch.from_numpy(column("observation") / self.scales),
                "action": torch.from_numpy(column("action").reshape(n, 1)),
                "next": {
                    "observation": torch.from_numpy(column("next_observation") / self.scales),
                    "reward": reward * self.config.reward_scale,
                    # A trial cut at 200 frames is truncated, not terminal: its value is bootstrapped.
                    "terminated": terminated,
                    "done": terminated | truncated,
                },
            },
            batch_size=[n],
        )

    def set_compile(self, compile: bool) -> None:
        """Switch between the compiled and the eager update (an execution choice: the state carries over).

        Args:
            compile: True for the compiled update (``SACConfig.compile``; on an untested torch or TorchRL it
                warns once and runs eagerly), False for the eager one.
        """
        if compile != self.config.compile:
            self._rebuild(self.config.replace(compile=compile), self.learner.state_dict())

    def set_buffer_size(self, size: int) -> None:
        """Change the buffer's capacity (0: keep every transition), keeping its most recent transitions.

        Args:
            size: the capacity in transitions, >= 0 (``SACConfig.buffer_size``); 0 keeps every one.
        """
        if size == self.config.buffer_size:
            return
        state = self.learner.state_dict()
        rows, cursor = state["buffer"], torch_internals.writer_cursor(state["buffer_writer"])
        if rows and len(rows["observation"]) == self.learner.buffer.storage.max_size:
            # A full ring buffer's oldest row is at the cursor: put the rows back in the order they came.
            rows = {k: _roll(v, cursor) for k, v in rows.items()}
        n = len(rows["observation"]) if rows else 0
        keep = min(n, size) if size else n
        state["buffer"] = {k: _tail(v, keep) for k, v in rows.items()} if keep else {}
        state["buffer_writer"] = torch_internals.writer_state(keep % size if size else keep, keep)
        self._rebuild(self.config.replace(buffer_size=size), state)

    def _rebuild(self, config: SACConfig, state: dict[str, Any]) -> None:
        """A new learner for ``config``, continuing from ``state`` (a learner's state_dict)."""
        self.config = config
        self.learner = SACLearner(config)
        self.learner.load_state_dict(state)

    # -- state ----------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """What it needs to go on exactly: the learner's state (``SACLearner.state_dict``) and the frame and trial
        counts."""
        return {
            "learner": self.learner.state_dict(),
            "frames_seen": self.frames_seen,
            "trials_seen": self.trials_seen,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from ``state``, a ``state_dict()`` of a trainer whose networks have the same shapes."""
        self.learner.load_state_dict(state["learner"])
        self.frames_seen = int(state["frames_seen"])
        self.trials_seen = int(state["trials_seen"])


def _roll(value: Any, start: int) -> Any:
    if isinstance(value, dict):
        return {k: _roll(v, start) for k, v in value.items()}
    return torch.cat([value[start:], value[:start]])


def _tail(value: Any, n: int) -> Any:
    if isinstance(value, dict):
        return {k: _tail(v, n) for k, v in value.items()}
    return value[len(value) - n :]
