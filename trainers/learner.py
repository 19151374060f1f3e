"""SACLearner: TorchRL's SACLoss, one Adam, SoftUpdate and a replay buffer; no env, no seat.

The learner stores transitions already scaled (observations by fixed scales,
rewards by ``reward_scale``) and runs gradient updates on batches sampled
uniformly from its buffer. Everything it needs to continue exactly where it
stopped (weights, optimiser moments, alpha, buffer, RNG) is in ``state_dict``.

A learner seeded (``SACLearner(config, seed=s)``), or switched with
``use_own_generator``, draws all its randomness (the batches' rows, the
actor's reparameterisation noise in the loss, the exploration noise of
``act``) from its own ``torch.Generator``, saved in ``state_dict``: ``act``
draws from it directly, and around an update (TorchRL's replay buffer and
loss draw from torch's global generator) its state is swapped into the global
one (``own_rng``). Its run then depends on its seed and data only, and
``trainers.population`` can train it beside others and draw exactly what it
would have drawn alone; ``coplay train`` builds its learners so
(``trainers.launch``). A learner built without either draws from torch's
global RNG, as it always did.
"""

from __future__ import annotations

import contextlib
import copy
import math
import threading
from collections.abc import Iterator
from typing import Any

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules.distributions.utils import safetanh_noeps
from torchrl.objectives import SACLoss, SoftUpdate

from trainers import networks, torch_internals
from trainers.config import SACConfig
from trainers.fast_update import LOSS_KEYS, FusedSACUpdate

# "Every transition kept" (buffer_size 0) still needs a capacity; the largest
# protocol (expert-agent, 160 trials of at most 200 frames) stores 32,000.
UNBOUNDED = 1_000_000


# Swapping a learner's generator into torch's global one is not thread-safe on its own (coplay serve runs a
# session per thread): one swap at a time. Only updates swap (act draws from the generator itself), so a
# session's frames never wait for another session's update. Only swaps take the lock: code that seeds or draws
# from the global RNG directly in another thread meanwhile (torch.manual_seed, building networks, a learner
# without a generator) can still interleave with a swap.
_GLOBAL_RNG = threading.RLock()
# A learner's generator seed, when not given, is drawn from torch's global RNG below this bound.
SEED_BOUND = 2**62


@contextlib.contextmanager
def own_rng(generator: torch.Generator) -> Iterator[None]:
    """Within this block torch's global CPU RNG is ``generator``'s stream; its state goes back to ``generator``."""
    with _GLOBAL_RNG:
        outside = torch.get_rng_state()
        torch.set_rng_state(generator.get_state())
        try:
            yield
        finally:
            generator.set_state(torch.get_rng_state())
            torch.set_rng_state(outside)


def fresh_seed(generator: torch.Generator) -> int:
    """The seed of a reset's fresh networks: one draw from the learner's generator (so a population's member
    resets to what the learner alone resets to)."""
    return int(torch.randint(0, SEED_BOUND, (), generator=generator).item())


def squash(preimage: torch.Tensor) -> torch.Tensor:
    """The actor's TanhNormal transform of a Gaussian draw: tanh, kept inside (-1, 1) as TorchRL keeps it."""
    return safetanh_noeps(preimage)


def _fused_adam(params: Any, lr: float) -> torch.optim.Adam:
    # One Adam over all networks is the same as one per network: Adam is per parameter.
    return torch.optim.Adam(params, lr=lr, fused=True)


class SACLearner:
    """SAC v1 (or v2) on TorchRL parts for one seat's 8-float observation and 1-D action.

    Without ``seed`` the initial weights are drawn from torch's global RNG, and
    so are the updates' and ``act``'s random numbers (``generator`` is None)
    until ``use_own_generator``. With ``seed`` the learner is the one
    ``torch.manual_seed(seed); SACLearner(config).use_own_generator()`` gives,
    and the global RNG's state is left as it was.

    Args:
        config: the hyperparameters (default ``SACConfig()``, the paper's learner).
        seed: seeds the initial weights and the learner's own generator; None draws from torch's global RNG.
    """

    def __init__(self, config: SACConfig | None = None, *, seed: int | None = None) -> None:
        self.config = config or SACConfig()
        self.generator: torch.Generator | None = None
        if seed is None:
            self._build()
        else:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed)
                self._build()
                self.use_own_generator()

    def use_own_generator(self) -> torch.Generator:
        """Draw from now on from a generator of this learner's own, seeded from torch's global RNG (once).

        Returns:
            The learner's generator (the one it already had, if any).
        """
        if self.generator is None:
            self.generator = torch.Generator().manual_seed(int(torch.randint(0, SEED_BOUND, ()).item()))
        return self.generator

    def _build(self) -> None:
        cfg = self.config
        self.actor = networks.make_actor(cfg)
        self.qvalue = networks.make_qvalue(cfg)
        self.value = networks.make_value(cfg) if cfg.version == "v1" else None
        v1 = self.value is not None
        self.loss = SACLoss(
            self.actor,
            self.qvalue,
            self.value,
            num_qvalue_nets=2,
            loss_function="l2",
            alpha_init=cfg.alpha_init,
            target_entropy=cfg.target_entropy,
            # The paper's v1: V's target from the current Q, Q's target from a Polyak target of V.
            delay_qvalue=not v1,
            delay_value=True,
            action_spec=networks.action_spec(),
        )
        self.loss.make_value_estimator(gamma=cfg.gamma)
        self.optimizer = _fused_adam(self.loss.parameters(), cfg.lr)
        self.target_updater = SoftUpdate(self.loss, eps=cfg.polyak)
        capacity = cfg.buffer_size or UNBOUNDED
        self.buffer = ReplayBuffer(storage=LazyTensorStorage(capacity), batch_size=cfg.batch_size)
        self.updates = 0
        # config.compile: the whole update (gather, loss, backward, Adam, Polyak) as one compiled graph, on the
        # torch and TorchRL releases it was tested with; on others a warning (once) and the eager update.
        compiled = cfg.compile and torch_internals.compiled_update_supported()
        self._fused = self._make_fused() if compiled else None

    def _make_fused(self) -> FusedSACUpdate:
        return FusedSACUpdate(self.loss, self.optimizer, self.config.polyak, key=repr(self.config))

    @property
    def compiled(self) -> bool:
        """Whether updates run as the compiled graph: ``config.compile``, on a tested torch and TorchRL."""
        return self._fused is not None

    # -- data -----------------------------------------------------------------------------------
    def add(self, batch: TensorDict) -> None:
        """Store scaled transitions: observation, action, and next observation, reward, done, terminated.

        Args:
            batch: a ``TensorDict`` of N transitions: ``observation`` [N, 8] (scaled), ``action`` [N, 1], and
                under ``next``: ``observation`` [N, 8], ``reward`` [N, 1] (scaled), ``terminated`` and ``done``
                [N, 1]. When the buffer is full, the oldest are overwritten.
        """
        self.buffer.extend(batch)

    def __len__(self) -> int:
        return len(self.buffer)

    # -- learning -------------------------------------------------------------------------------
    def update(self, n: int = 1) -> dict[str, float]:
        """Run ``n`` gradient updates; the last one's losses (empty if the buffer is still empty).

        Args:
            n: the number of updates, each on a batch of ``batch_size`` transitions drawn uniformly from the buffer.

        Returns:
            The last update's ``loss_actor``, ``loss_qvalue``, ``loss_alpha``, ``loss_value`` (v1 only),
                ``alpha`` and ``entropy``; ``{}`` for n <= 0 or an empty buffer.
        """
        if n <= 0 or len(self.buffer) == 0:
            return {}
        # SACLoss v1 gives each Q network one half of the batch: a doubled batch gives each all of it.
        doubled = self.value is not None and self.config.twin_q_full_batch
        with own_rng(self.generator) if self.generator is not None else contextlib.nullcontext():
            if self._fused is not None:
                return self._fused_updates(self._fused, n, doubled)
            losses: TensorDict | None = None
            for _ in range(n):
                batch = self.buffer.sample()
                if doubled:
                    batch = torch.cat([batch, batch])
                losses = self._update_step(batch)
                self.updates += 1
        assert losses is not None  # n > 0
        return {k: float(v) for k, v in losses.items()}

    def _fused_updates(self, fused: FusedSACUpdate, n: int, doubled: bool) -> dict[str, float]:
        # ReplayBuffer.sample costs about as much as a compiled update: draw the rows the way its RandomSampler
        # does (the same torch.randint, so eager and compiled runs see the same batches) and let the graph
        # gather them from the storage's preallocated tensors.
        storage = torch_internals.storage_rows(self.buffer.storage)
        rows, size = len(self.buffer), self.config.batch_size
        losses: tuple[torch.Tensor, ...] = ()
        for _ in range(n):
            index = torch.randint(0, rows, (size,))
            self._floor_alpha()
            losses = fused(storage, torch.cat([index, index]) if doubled else index)
            self.updates += 1
        keys = LOSS_KEYS if self.value is not None else tuple(k for k in LOSS_KEYS if k != "loss_value")
        return {k: float(v) for k, v in zip(LOSS_KEYS, losses, strict=True) if k in keys}

    def _update_step(self, batch: TensorDict) -> TensorDict:
        self._floor_alpha()
        losses = self.loss(batch)
        total = losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_alpha"]
        if "loss_value" in losses.keys():
            total = total + losses["loss_value"]
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        self.target_updater.step()
        return losses.select(*(k for k in losses.keys() if k.startswith("loss_")), "alpha", "entropy").detach()

    def _floor_alpha(self) -> None:
        # SACConfig.alpha_min, as SACLoss(min_alpha=...) applies it: log alpha clamped in place before the update
        # reads it. Done here, outside the loss, so the compiled update's graph is the paper's.
        if self.config.alpha_min > 0.0:
            with torch.no_grad():
                self.loss.log_alpha.clamp_(min=math.log(self.config.alpha_min))

    def reset(self) -> None:
        """Fresh networks, alpha and Adam (``SACConfig.reset_offline``), the buffer, update count and generator
        kept: the new weights are ``SACLearner(config, seed=s)``'s, ``s`` one draw from this learner's generator."""
        fresh = SACLearner(self.config, seed=fresh_seed(self.use_own_generator()))
        self.loss.load_state_dict(fresh.loss.state_dict())
        self.optimizer.load_state_dict(copy.deepcopy(fresh.optimizer.state_dict()))
        if self._fused is not None:
            self._fused = self._make_fused()

    # -- acting ---------------------------------------------------------------------------------
    @torch.no_grad()
    def act(self, observation: torch.Tensor, *, deterministic: bool) -> torch.Tensor:
        """Actions for scaled observations [..., 8]: sampled in training, tanh(loc) in tests.

        Args:
            observation: scaled observations [..., 8].
            deterministic: True for the mean action tanh(loc); False samples from the tanh-squashed Gaussian
                (from the learner's generator when it has one).

        Returns:
            Actions [..., 1] in [-1, 1].
        """
        if deterministic or self.generator is None:
            td = TensorDict({"observation": observation}, batch_size=observation.shape[:-1])
            mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
            with set_exploration_type(mode):
                return self.actor(td)["action"]
        # The actor's TanhNormal sample, its Gaussian noise drawn from the learner's generator.
        loc, scale = self.actor.module[0].module(observation)
        return squash(loc + torch.randn(loc.shape, generator=self.generator) * scale)

    # -- state ----------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Everything it needs to continue exactly: the loss's networks and alpha, Adam's state, the update count,
        the buffer's rows with its writer's cursor, and its own generator's state when it has one."""
        n = len(self.buffer)
        return {
            "loss": self.loss.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "updates": self.updates,
            # Rows in storage order with the writer's cursor: a restored ring buffer overwrites the same rows. Copied:
            # a slice of the storage is a view, and torch.save writes a view's whole storage (the capacity, a
            # million rows unbounded: 74 MB for a run of 1,600 frames).
            "buffer": self.buffer[:n].clone().to_dict() if n else {},
            "buffer_writer": self.buffer.writer.state_dict(),
            **({"generator": self.generator.get_state()} if self.generator is not None else {}),
        }

    def load_state_dict(self, state: dict[str, Any], *, buffer: bool = True) -> None:
        """Continue from ``state`` (a ``state_dict()``); ``buffer=False`` keeps the buffer as it is.

        Args:
            state: a ``state_dict()`` of a learner whose networks have the same shapes.
            buffer: restore the buffer's rows and cursor from ``state``; False keeps this learner's buffer.
        """
        self.loss.load_state_dict(state["loss"])
        # Adam's load keeps the given moment tensors: copy them so two learners never share state.
        self.optimizer.load_state_dict(copy.deepcopy(state["optimizer"]))
        self.updates = int(state["updates"])
        if buffer:
            self.buffer.empty()
            if state["buffer"]:
                rows = state["buffer"]
                self.buffer.extend(TensorDict(rows, batch_size=[len(rows["observation"])]))
            self.buffer.writer.load_state_dict(state["buffer_writer"])
        if "generator" in state:  # a learner with its own generator goes on with it
            if self.generator is None:
                self.generator = torch.Generator()
            self.generator.set_state(state["generator"].clone())
        if self._fused is not None:
            self._fused = self._make_fused()  # the optimiser's and targets' tensors may be new objects
