"""PopulationLearner: K SAC learners of one configuration, updated together as stacked tensors.

A population holds K members' parameters stacked along a first dimension of
size K (actor, twin Q, V and its Polyak target for SAC v1, the Q targets for
v2, log-alpha), their Adam moments and step counts, one replay storage per
member (the same capacity each; members may hold different numbers of
transitions) and one ``torch.Generator`` per member. One update is one call
of one function over all K members (``torch.compile``-d when
``config.compile``): the SAC loss written on batched matrix products
(``torch.baddbmm``), one ``torch.autograd.grad`` of the members' summed
losses (member k's gradient is that of its own loss), Adam on the stacked
tensors and the Polyak update. For 2 x 32 networks an update's cost is
Python and dispatch, not arithmetic, so K members cost little more than one.

The update is TorchRL's ``SACLoss`` as ``trainers.learner.SACLearner``
configures it, written out: the same batch doubling for v1's twin Q, the same
targets, the same TanhNormal log-probability, the same order of random draws.
Randomness is drawn per member, outside the batched function, from that
member's generator, in the order the learner alone draws it (the batch's
rows, then v1's value-loss noise or v2's next-action noise, then the actor
loss's noise), so member k's draws depend neither on K nor on the other
members, and a member trained in a population equals the ``SACLearner``
trained alone from the same state and data, up to float rounding
(``tests/test_population.py``). A member that is given fewer updates than
another in one call (``update([n_0, ..., n_K-1])``) is masked in the others:
its tensors, step count and generator are left as they were.

``member(k)`` is member k as a ``SACLearner`` (``member_state_dict(k)`` its
state), so a member's checkpoint is an ordinary ``agent-SEAT.pt``
(``trainers.checkpoint``) that every command reads.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence
from typing import Any

import torch
from tensordict import TensorDictBase

from coplay.core.errors import ConfigError
from trainers import torch_internals
from trainers.config import SACConfig
from trainers.fast_update import LOSS_KEYS
from trainers.learner import UNBOUNDED, SACLearner, fresh_seed, squash
from trainers.stacked import split_q, stacked_gaussian, stacked_mlp, tanh_normal_sample, twin_q

# Prefixes of SACLoss's state keys, by role.
ACTOR, QVALUE, VALUE = "actor_network_params.", "qvalue_network_params.", "value_network_params."
LOG_ALPHA = "log_alpha"
# The keys every stored transition needs, in the order the update takes them (SACTrainer stores ("next", "done")
# too: kept, not read).
REQUIRED = (("observation",), ("action",), ("next", "observation"), ("next", "reward"), ("next", "terminated"))
# Rows a member's storage starts with when its capacity is large; it doubles as it fills, up to the capacity.
FIRST_ROWS = 4096
# The update's columns of the packed storage: observation, action, next observation, reward, terminated.
_WIDTHS = (8, 1, 8, 1, 1)
_COLUMNS = sum(_WIDTHS)


@dataclasses.dataclass(frozen=True)
class _Layout:
    """Where each network's tensors are in the parameter list, and the numbers that shape the graph."""

    actor: tuple[int, int]  # [start, stop) in params
    qvalue: tuple[int, int]
    value: tuple[int, int] | None  # v1 only
    sources: tuple[int, ...]  # params index of each target's online tensor
    doubled: bool  # v1 with twin_q_full_batch: each Q network sees the whole batch
    log_std: tuple[float, float]
    gamma: float
    target_entropy: float
    lr: float
    betas: tuple[float, float]
    eps: float
    polyak: float


def _check_configs(configs: Sequence[SACConfig]) -> SACConfig:
    first = configs[0]
    for i, other in enumerate(configs[1:], start=1):
        if other != first:
            a, b = first.to_dict(), other.to_dict()
            differ = {name: (a[name], b[name]) for name in a if a[name] != b[name]}
            raise ConfigError(
                f"a population's members share one SAC configuration; member {i} differs from member 0 in {differ}"
            )
    return first


class PopulationLearner:
    """K SAC learners of one ``config``, updated in one (compiled) call for all K.

    ``PopulationLearner(config, seeds=[s_0, ...])``: member k starts as
    ``SACLearner(config, seed=s_k)``. ``PopulationLearner(config, k=K)``: K
    learners built one after another from torch's global RNG, as K
    ``SACLearner(config)`` would be. ``config`` may be a list of K
    configurations, which must be equal. ``PopulationLearner.from_learners``
    takes existing learners (their state is copied; their generators are
    shared, so a learner that acts between updates draws from the same stream
    its member updates from; a learner on torch's global RNG is first given
    its own, ``SACLearner.use_own_generator``).
    """

    def __init__(
        self,
        config: SACConfig | Sequence[SACConfig] | None = None,
        seeds: Sequence[int] | None = None,
        *,
        k: int | None = None,
    ) -> None:
        configs = list(config) if isinstance(config, Sequence) else None
        if seeds is not None:
            seeds = [int(s) for s in seeds]
            if k is not None and k != len(seeds):
                raise ValueError(f"k={k} but {len(seeds)} seeds were given")
            k = len(seeds)
        elif k is None:
            k = len(configs) if configs is not None else None
            if k is None:
                raise ValueError("give the population's size: seeds=[...] or k=K")
        if not isinstance(k, int) or isinstance(k, bool) or k < 1:
            raise ValueError(f"a population needs at least one member, got k={k!r}")
        if configs is None:
            configs = [config or SACConfig()] * k  # type: ignore[list-item]
        elif len(configs) != k:
            raise ValueError(f"{len(configs)} configurations for a population of {k}")
        cfg = _check_configs(configs)
        learners = [SACLearner(cfg, seed=None if seeds is None else seeds[i]) for i in range(k)]
        self._adopt(learners)

    @classmethod
    def from_learners(cls, learners: Sequence[SACLearner]) -> PopulationLearner:
        """A population whose member k starts in the state of ``learners[k]`` (same configuration for all)."""
        learners = list(learners)
        if not learners:
            raise ValueError("a population needs at least one member, got no learners")
        for i, learner in enumerate(learners):
            if not isinstance(learner, SACLearner):
                raise TypeError(f"learner {i} is a {type(learner).__name__}, not a trainers.SACLearner")
        _check_configs([learner.config for learner in learners])
        population = cls.__new__(cls)
        population._adopt(learners)
        return population

    # -- building -------------------------------------------------------------------------------
    def _adopt(self, learners: list[SACLearner]) -> None:
        self.config = cfg = learners[0].config
        self.k = len(learners)
        template = learners[0]
        group = template.optimizer.param_groups[0]
        states = [learner.state_dict() for learner in learners]
        by_pointer = {t.data_ptr(): key for key, t in template.loss.state_dict(keep_vars=True).items()}
        # The optimiser's parameter order (log_alpha, actor, [value,] Q), named by SACLoss's state keys.
        self.param_keys = [by_pointer[p.data_ptr()] for p in group["params"]]
        self.target_keys = [key for key in states[0]["loss"] if key.startswith("target_")]
        self.buffer_keys = [key for key in states[0]["loss"] if key not in self.param_keys + self.target_keys]

        def stacked(key: str) -> torch.Tensor:
            return torch.stack([s["loss"][key].detach() for s in states]).clone()

        self.params = [stacked(key).requires_grad_(True) for key in self.param_keys]
        self.targets = [stacked(key) for key in self.target_keys]
        self.loss_buffers = {key: states[0]["loss"][key].clone() for key in self.buffer_keys}
        self.exp_avgs, self.exp_avg_sqs = [], []
        steps = []
        for i, _ in enumerate(self.param_keys):
            moments = [s["optimizer"]["state"].get(i) for s in states]
            zeros = torch.zeros_like(self.params[i][0])
            self.exp_avgs.append(torch.stack([m["exp_avg"] if m else zeros for m in moments]).clone())
            self.exp_avg_sqs.append(torch.stack([m["exp_avg_sq"] if m else zeros for m in moments]).clone())
            steps.append([float(m["step"]) if m else 0.0 for m in moments])
        if any(row != steps[0] for row in steps):
            raise ValueError("a learner's Adam step counts differ between its parameters: not one Adam")
        self.steps = torch.tensor(steps[0] if steps else [0.0] * self.k, dtype=torch.float64)
        self.param_group = {key: value for key, value in group.items() if key != "params"}
        self.updates = [int(s["updates"]) for s in states]
        self.generators = [learner.use_own_generator() for learner in learners]

        def span(prefix: str) -> tuple[int, int] | None:
            where = [i for i, key in enumerate(self.param_keys) if key.startswith(prefix)]
            if not where:
                return None
            assert where == list(range(where[0], where[-1] + 1))
            return where[0], where[-1] + 1

        position = {key: i for i, key in enumerate(self.param_keys)}
        actor, qvalue = span(ACTOR), span(QVALUE)
        assert actor is not None and qvalue is not None and self.param_keys[0] == LOG_ALPHA
        self.layout = _Layout(
            actor=actor,
            qvalue=qvalue,
            value=span(VALUE),
            sources=tuple(position[key[len("target_") :]] for key in self.target_keys),
            doubled=template.value is not None and cfg.twin_q_full_batch,
            log_std=(cfg.log_std_min, cfg.log_std_max),
            gamma=float(cfg.gamma),
            target_entropy=float(cfg.target_entropy),
            lr=float(group["lr"]),
            betas=(float(group["betas"][0]), float(group["betas"][1])),
            eps=float(group["eps"]),
            polyak=float(cfg.polyak),
        )
        if group["weight_decay"] or group["amsgrad"] or group["maximize"]:
            raise ValueError("PopulationLearner implements plain Adam only")
        # Replay storage: one packed tensor [K, rows, columns] (see _lay_out); each member's ring buffer is
        # RoundRobinWriter's (cursor, write count), its rows in the same places.
        self.capacity = cfg.buffer_size or UNBOUNDED
        self.columns: dict[tuple[str, ...], tuple[int, int, torch.dtype, tuple[int, ...]]] = {}
        self.rows = torch.zeros((self.k, 1, 0))
        self.sizes = [0] * self.k
        self.cursors = [0] * self.k
        self.write_counts = [0] * self.k
        for member, state in enumerate(states):
            if state["buffer"]:
                self._write(member, _flatten(state["buffer"]))
            self.cursors[member] = torch_internals.writer_cursor(state["buffer_writer"])
            self.write_counts[member] = int(state["buffer_writer"].get("_write_count", self.sizes[member]))
        self.compiled = cfg.compile and torch_internals.compiled_update_supported()
        self._draws: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None
        self._traced = False
        self._marked: torch.Tensor | None = None

    # -- data -----------------------------------------------------------------------------------
    def __len__(self) -> int:
        return self.k

    def add(self, member: int, batch: TensorDictBase) -> None:
        """Store scaled transitions in ``member``'s buffer, as ``SACLearner.add`` does."""
        self._check_member(member)
        rows = {key: batch.get(key) for key in batch.keys(include_nested=True, leaves_only=True)}
        rows = {(key,) if isinstance(key, str) else tuple(key): value for key, value in rows.items()}
        self._write(member, rows)

    def _write(self, member: int, rows: dict[tuple[str, ...], torch.Tensor]) -> None:
        missing = [key for key in REQUIRED if key not in rows]
        if missing:
            raise ValueError(f"transitions for member {member} lack {missing}")
        n = len(rows[("observation",)])
        if n == 0:
            return
        if not self.columns:
            self._lay_out(rows, n)
        if set(rows) != set(self.columns):
            raise ValueError(
                f"transitions for member {member} have keys {sorted(rows)}, stored: {sorted(self.columns)}"
            )
        allocated = self.rows.shape[1]
        needed = min(self.capacity, self.write_counts[member] + n)
        if needed > allocated:
            grown = allocated
            while grown < needed:
                grown *= 2
            bigger = torch.zeros((self.k, min(grown, self.capacity), self.rows.shape[2]))
            bigger[:, :allocated] = self.rows
            self.rows = bigger
        index = torch.arange(self.cursors[member], self.cursors[member] + n) % self.capacity
        for key, value in rows.items():
            start, stop, dtype, shape = self.columns[key]
            if tuple(value.shape[1:]) != shape or value.dtype != dtype:
                raise ValueError(
                    f"transitions' {key} for member {member} are {value.dtype} {tuple(value.shape[1:])}, "
                    f"stored {dtype} {shape}"
                )
            self.rows[member, index, start:stop] = value.reshape(n, -1).to(torch.float32)
        self.cursors[member] = (self.cursors[member] + n) % self.capacity
        self.write_counts[member] += n
        self.sizes[member] = min(self.write_counts[member], self.capacity)

    def _lay_out(self, rows: dict[tuple[str, ...], torch.Tensor], n: int) -> None:
        # Every stored key a column range of one float32 tensor [K, rows, columns] (one gather per batch), the
        # update's keys first; booleans as 0 and 1, given back as booleans.
        start = 0
        for key in (*REQUIRED, *sorted(set(rows) - set(REQUIRED))):
            value = rows[key]
            if value.dtype not in (torch.float32, torch.bool):
                raise ValueError(f"transitions' {key} are {value.dtype}; stored transitions are float32 or bool")
            width = math.prod(value.shape[1:])
            if key in REQUIRED and width != _WIDTHS[REQUIRED.index(key)]:
                wanted = _WIDTHS[REQUIRED.index(key)]
                raise ValueError(f"transitions' {key} have {width} numbers per row, the update needs {wanted}")
            self.columns[key] = (start, start + width, value.dtype, tuple(value.shape[1:]))
            start += width
        self.rows = torch.zeros((self.k, min(self.capacity, max(FIRST_ROWS, n)), start))

    # -- learning -------------------------------------------------------------------------------
    def update(self, n: int | Sequence[int] = 1) -> list[dict[str, float]]:
        """``n`` updates for every member (or ``n[k]`` for member k); each member's last losses.

        A member with an empty buffer, or given 0 updates, is left as it was (its losses: ``{}``).
        """
        counts = [int(n)] * self.k if isinstance(n, int) else [int(c) for c in n]
        if len(counts) != self.k or any(c < 0 for c in counts):
            raise ValueError(f"update takes one count >= 0, or {self.k} of them (one per member), got {n!r}")
        counts = [c if self.sizes[m] else 0 for m, c in enumerate(counts)]
        steps = max(counts, default=0)
        if steps == 0:
            return [{} for _ in range(self.k)]
        index, eps1, eps2 = self._buffers()
        last: torch.Tensor | None = None
        for step in range(steps):
            members = [m for m in range(self.k) if counts[m] > step]
            for m in members:
                g = self.generators[m]
                # What SACLearner draws per update, in its order: the rows (torch.randint), then the loss's noise.
                index[m].random_(0, self.sizes[m], generator=g)
                eps1[m].normal_(generator=g)
                eps2[m].normal_(generator=g)
            everyone = len(members) == self.k
            active = torch.ones(self.k, dtype=torch.bool) if everyone else torch.zeros(self.k, dtype=torch.bool)
            if not everyone:
                active[members] = True
            losses = self._step(index, eps1, eps2, active)
            last = losses if last is None or everyone else torch.where(active, losses, last)
            for m in members:
                self.updates[m] += 1
        assert last is not None
        keys = LOSS_KEYS if self.layout.value is not None else tuple(k for k in LOSS_KEYS if k != "loss_value")
        values = last.tolist()
        return [
            {key: values[i][m] for i, key in enumerate(LOSS_KEYS) if key in keys} if counts[m] else {}
            for m in range(self.k)
        ]

    def _buffers(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        if self._draws is None:
            batch = self.config.batch_size
            rows = 2 * batch if self.layout.doubled else batch
            self._draws = (
                torch.zeros((self.k, batch), dtype=torch.long),
                torch.zeros((self.k, rows, 1)),
                torch.zeros((self.k, rows, 1)),
            )
        return self._draws

    def _step(self, index: torch.Tensor, eps1: torch.Tensor, eps2: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
        if self.config.alpha_min > 0.0:
            # SACLearner._floor_alpha for the members this step updates; the others keep theirs as it is.
            with torch.no_grad():
                log_alpha = self.params[0]
                log_alpha.copy_(torch.where(active, log_alpha.clamp(min=math.log(self.config.alpha_min)), log_alpha))
        args = (
            self.params, self.exp_avgs, self.exp_avg_sqs, self.steps, self.targets,
            self.rows, index, eps1, eps2, active, self.layout,
        )  # fmt: skip
        if not self.compiled:
            return population_update(*args)
        if self._marked is not self.rows:
            # The storage grows (doubling) as members fill it: one graph for every size, not one each.
            torch_internals.mark_dynamic(self.rows, 1)
            self._marked = self.rows
        with torch_internals.autograd_tracing(), torch_internals.static_shapes():
            if self._traced:
                return _compiled()(*args)
            with torch_internals.quiet_tracing_warnings():
                losses = _compiled()(*args)
            self._traced = True
            return losses

    def reset(self, member: int) -> None:
        """Member ``member`` starts afresh as ``SACLearner.reset`` does (the same draw, the same weights)."""
        self._check_member(member)
        fresh = SACLearner(self.config, seed=fresh_seed(self.generators[member])).loss.state_dict()
        with torch.no_grad():
            for key, value in zip(self.param_keys, self.params, strict=True):
                value[member] = fresh[key]
            for key, value in zip(self.target_keys, self.targets, strict=True):
                value[member] = fresh[key]
            for moments in (*self.exp_avgs, *self.exp_avg_sqs):
                moments[member] = 0.0
            self.steps[member] = 0.0

    # -- acting ---------------------------------------------------------------------------------
    @torch.no_grad()
    def act(self, observation: torch.Tensor, *, deterministic: bool) -> torch.Tensor:
        """Every member's action for scaled observations [K, ..., 8]; sampled from each member's generator."""
        if observation.shape[0] != self.k:
            raise ValueError(f"act takes observations [K={self.k}, ..., 8], got {tuple(observation.shape)}")
        lo, hi = self.layout.actor
        weights = self.params[lo:hi]
        shape = observation.shape
        flat = observation.reshape(self.k, -1, shape[-1])
        loc, scale = stacked_gaussian(flat, weights, self.layout.log_std)
        if deterministic:
            return torch.tanh(loc).reshape(*shape[:-1], -1)
        noise = torch.stack([torch.randn(loc.shape[1:], generator=g) for g in self.generators])
        return squash(loc + noise * scale).reshape(*shape[:-1], -1)

    # -- members --------------------------------------------------------------------------------
    def _check_member(self, member: int) -> None:
        if not isinstance(member, int) or not 0 <= member < self.k:
            raise IndexError(f"member {member!r} is not in a population of {self.k}")

    def member_state_dict(self, member: int, *, buffer: bool = True) -> dict[str, Any]:
        """Member ``member``'s state as ``SACLearner.state_dict`` gives it (copies, not views).

        ``buffer=False`` leaves the transitions out (``"buffer"`` is then ``{}``).
        """
        self._check_member(member)
        loss = dict(self.loss_buffers)
        for key, value in zip(self.param_keys, self.params, strict=True):
            loss[key] = value[member].detach().clone()
        for key, value in zip(self.target_keys, self.targets, strict=True):
            loss[key] = value[member].clone()
        loss = {key: loss[key].clone() for key in self._loss_order()}
        step = float(self.steps[member])
        state: dict[int, dict[str, torch.Tensor]] = {}
        if step > 0:
            for i, _ in enumerate(self.param_keys):
                state[i] = {
                    "step": torch.tensor(step, dtype=torch.float32),
                    "exp_avg": self.exp_avgs[i][member].clone(),
                    "exp_avg_sq": self.exp_avg_sqs[i][member].clone(),
                }
        optimizer = {"state": state, "param_groups": [{**self.param_group, "params": list(range(len(self.params)))}]}
        n = self.sizes[member] if buffer else 0
        rows: dict[str, Any] = {}
        if n:
            for key, (start, stop, dtype, shape) in self.columns.items():
                node = rows
                for part in key[:-1]:
                    node = node.setdefault(part, {})
                node[key[-1]] = self.rows[member, :n, start:stop].reshape(n, *shape).to(dtype, copy=True)
        return {
            "loss": loss,
            "optimizer": optimizer,
            "updates": self.updates[member],
            "buffer": rows,
            "buffer_writer": torch_internals.writer_state(self.cursors[member], self.write_counts[member]),
            "generator": self.generators[member].get_state(),
        }

    def _loss_order(self) -> list[str]:
        if not hasattr(self, "_order"):
            self._order = list(SACLearner(self.config.replace(compile=False)).loss.state_dict())
        return self._order

    def member(self, member: int) -> SACLearner:
        """Member ``member`` as a new ``SACLearner`` (its own copy of the state and of the generator's state)."""
        learner = SACLearner(self.config)
        learner.load_state_dict(self.member_state_dict(member))
        return learner

    def write_member(self, member: int, learner: SACLearner, *, buffer: bool = True) -> None:
        """Load member ``member``'s state into ``learner`` (one of the same configuration).

        ``buffer=False`` leaves ``learner``'s buffer alone: for a learner that was given the same transitions.
        """
        learner.load_state_dict(self.member_state_dict(member, buffer=buffer), buffer=buffer)

    def actor_state_dict(self, member: int) -> dict[str, torch.Tensor]:
        """Member ``member``'s actor weights, as ``SACLearner.actor.state_dict()`` names them."""
        self._check_member(member)
        lo, hi = self.layout.actor
        return {
            key[len(ACTOR) :]: value[member].detach().clone()
            for key, value in zip(self.param_keys[lo:hi], self.params[lo:hi], strict=True)
        }


def _flatten(rows: dict[str, Any], prefix: tuple[str, ...] = ()) -> dict[tuple[str, ...], torch.Tensor]:
    flat: dict[tuple[str, ...], torch.Tensor] = {}
    for key, value in rows.items():
        if isinstance(value, dict):
            flat.update(_flatten(value, (*prefix, key)))
        else:
            flat[(*prefix, key)] = value
    return flat


# -- the batched update ---------------------------------------------------------------------------
def population_update(
    params: list[torch.Tensor],
    exp_avgs: list[torch.Tensor],
    exp_avg_sqs: list[torch.Tensor],
    steps: torch.Tensor,
    targets: list[torch.Tensor],
    rows: torch.Tensor,
    index: torch.Tensor,
    eps1: torch.Tensor,
    eps2: torch.Tensor,
    active: torch.Tensor,
    layout: _Layout,
) -> torch.Tensor:
    """One SAC update of every member (in place); the losses [len(LOSS_KEYS), K] in ``LOSS_KEYS`` order.

    ``index`` [K, batch] are the rows drawn, ``eps1`` and ``eps2`` the loss's noise [K, rows, 1]; members
    whose ``active`` is False keep every tensor as it was.
    """
    k, batch = index.shape
    capacity, width = rows.shape[1], rows.shape[2]
    # One gather of the packed rows: member m's row i is row m * capacity + i of the flattened storage.
    offsets = torch.arange(k).unsqueeze(1) * capacity
    picked = rows.reshape(k * capacity, width).index_select(0, (index + offsets).reshape(-1)).reshape(k, batch, width)
    obs, act, nxt, reward, terminated = picked[..., :_COLUMNS].split(_WIDTHS, dim=-1)
    log_alpha = params[0]
    actor = params[slice(*layout.actor)]
    q = params[slice(*layout.qvalue)]
    target_of = dict(zip(layout.sources, targets, strict=True))
    alpha = log_alpha.detach().exp().unsqueeze(1)  # [K, 1]
    q_frozen = [t.detach() for t in q]
    not_terminated = (terminated == 0).int()
    zero = torch.zeros(k)
    # SAC v1 with twin_q_full_batch runs TorchRL's loss on the batch twice over (rows b and batch + b are the
    # same transition, with noise of their own): computed here on the distinct rows, repeated where the noise
    # makes the rows differ (the same numbers, fewer of them).
    repeat = 2 if layout.doubled else 1

    def doubled(x: torch.Tensor) -> torch.Tensor:
        return torch.cat([x, x], dim=1) if repeat == 2 else x

    obs_n = doubled(obs)
    if layout.value is not None:
        value = params[slice(*layout.value)]
        target_value = [target_of[i] for i in range(*layout.value)]
        with torch.no_grad():
            next_value = stacked_mlp(nxt, target_value)
            q_target = (reward + layout.gamma * not_terminated * next_value).squeeze(-1)  # [K, batch]
        if repeat == 2:
            # TorchRL's Q network i on the i-th half of the doubled batch: both on the whole batch.
            loss_q = ((twin_q(obs, act, q) - q_target.unsqueeze(1)) ** 2).reshape(k, 2 * batch).mean(-1)
        else:
            halves = q_target.reshape(k, 2, batch // 2)
            loss_q = ((split_q(obs, act, q) - halves) ** 2).reshape(k, batch).mean(-1)
        # V's target from the current Q and actor (both frozen) and the value loss's noise.
        pred_v = doubled(stacked_mlp(obs, value).squeeze(-1))
        with torch.no_grad():
            loc, scale = stacked_gaussian(obs, [t.detach() for t in actor], layout.log_std)
            a1, lp1 = tanh_normal_sample(doubled(loc), doubled(scale), eps1)
            v_target = twin_q(obs_n, a1, q_frozen).min(1)[0] - alpha * lp1
        loss_v = ((pred_v - v_target) ** 2).mean(-1)
    else:
        target_q = [target_of[i] for i in range(*layout.qvalue)]
        with torch.no_grad():
            a1, lp1 = tanh_normal_sample(*stacked_gaussian(nxt, [t.detach() for t in actor], layout.log_std), eps1)
            next_value = (twin_q(nxt, a1, target_q) - (alpha * lp1).unsqueeze(1)).min(1)[0].unsqueeze(-1)
            q_target = (reward + layout.gamma * not_terminated * next_value).squeeze(-1)
        pred = twin_q(obs, act, q)
        loss_q = ((pred - q_target.unsqueeze(1)) ** 2).sum(1).mean(-1)
        loss_v = zero
    loc, scale = stacked_gaussian(obs, actor, layout.log_std)
    a2, lp2 = tanh_normal_sample(doubled(loc), doubled(scale), eps2)
    loss_actor = (alpha * lp2 - twin_q(obs_n, a2, q_frozen).min(1)[0]).mean(-1)
    log_prob = lp2.detach()
    loss_alpha = (-log_alpha.unsqueeze(1) * (log_prob + layout.target_entropy)).mean(-1)
    total = loss_actor + loss_q + loss_alpha
    if layout.value is not None:
        total = total + loss_v
    grads = torch.autograd.grad(total.sum(), params)

    with torch.no_grad():
        beta1, beta2 = layout.betas
        new_steps = steps + active.to(steps.dtype)
        # torch's single-tensor Adam: bias corrections in double, then as float32 factors.
        step_size = (layout.lr / (1 - beta1**new_steps)).to(torch.float32)
        correction2 = (1 - beta2**new_steps).sqrt().to(torch.float32)
        for p, g, m, v in zip(params, grads, exp_avgs, exp_avg_sqs, strict=True):
            shape = (k,) + (1,) * (p.dim() - 1)
            on = active.view(shape)
            m_new = m.lerp(g, 1 - beta1)
            v_new = v * beta2 + (1 - beta2) * (g * g)
            denom = v_new.sqrt() / correction2.view(shape) + layout.eps
            p_new = p - step_size.view(shape) * (m_new / denom)
            m.copy_(torch.where(on, m_new, m))
            v.copy_(torch.where(on, v_new, v))
            p.copy_(torch.where(on, p_new, p))
        steps.copy_(new_steps)
        for target, source in zip(targets, layout.sources, strict=True):
            on = active.view((k,) + (1,) * (target.dim() - 1))
            target.copy_(torch.where(on, target.lerp(params[source], 1.0 - layout.polyak), target))
        alpha_out = alpha.squeeze(1)
        return torch.stack([loss_actor, loss_q, loss_v, loss_alpha, alpha_out, -log_prob.mean(-1)]).detach()


@functools.cache
def _compiled() -> Any:
    return torch_internals.compile_update(population_update)
