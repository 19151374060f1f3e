"""LearnedPopulation: K trained agents of one network shape and seat, acting in one batched forward.

The agents' actor heads are stacked (``torch.func.stack_module_state``): every
parameter gains a leading dimension of K. ``actions`` then runs all K networks
at once, agent k on its own observations ([K, M, 8]) or all on the same ones
([M, 8]), each scaling the observations by its own observation scales, and
returns the K x M mean actions tanh(loc). The MLP's layers run as batched
matrix products over the stacked weights (``baddbmm``, in row blocks that stay
in cache); a head of any other make runs through ``functional_call`` under
``vmap``. Either way agent k's actions are its ``LearnedPartner.actions`` up to
float rounding (on one machine the matrix products of [M, 8] batches round the
same, so the test-drive's actions come out bit for bit as one agent at a time).

``actions`` is the test-drive's path, in float32 like ``LearnedPartner.actions``. ``play_actions`` and
``actions_of`` (what cross-play's worlds act by) are the play path, in float64 like ``LearnedPartner.act``
(stacked weights cast once, at construction): their float32 actions are each agent's own ``act``, bit for bit
but at exact rounding ties, however many rows the batch holds.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.func import functional_call, stack_module_state

from coplay.play.partner import OBSERVATION_SIZE
from partners.actor import GaussianHead
from partners.learned import LearnedPartner

# Rows per block: K x rows x hidden activations of about 1 MiB stay in a core's cache (the drive's speed).
CACHE_FLOATS = 1 << 18


class LearnedPopulation:
    """K agents (agent files or ``LearnedPartner``s) of one seat and network shape, stacked for one forward.

    Args:
        agents: the K agents, in order (agent k is row k of every result): agent files, ``LearnedPartner``s, or
            both; all for one seat, with networks of one shape (layers x hidden).

    Raises:
        TypeError: one agent file or ``LearnedPartner`` rather than a sequence of them.
        ValueError: no agents, agents for different seats, or networks of different shapes.
        CheckpointError: an agent file that cannot be used (see ``read_agent_file``).
    """

    def __init__(self, agents: Sequence[str | Path | LearnedPartner]) -> None:
        if isinstance(agents, (str, Path, LearnedPartner)):
            raise TypeError("LearnedPopulation takes a sequence of agent files or LearnedPartners, not one")
        members = [a if isinstance(a, LearnedPartner) else LearnedPartner(a) for a in agents]
        if not members:
            raise ValueError("a LearnedPopulation needs at least one agent")
        seats = {m.seat for m in members}
        if len(seats) > 1:
            by_seat = {m.name: m.seat for m in members}
            raise ValueError(f"the agents are for different seats, so they cannot act as one population: {by_seat}")
        shapes = {m.shape for m in members}
        if len(shapes) > 1:
            by_shape = {m.name: f"{m.shape.layers} x {m.shape.hidden}" for m in members}
            raise ValueError(
                f"the agents' networks differ in shape (layers x hidden), so they cannot be stacked: {by_shape}"
            )
        self.members = members
        self.seat = members[0].seat
        self.shape = members[0].shape
        heads = [m._head for m in members]
        params, buffers = stack_module_state(heads)
        self._params = {name: p.detach() for name, p in params.items()}
        self._buffers = buffers
        self._base = copy.deepcopy(heads[0]).to("meta")  # the structure only: functional_call supplies the tensors
        self._scales = torch.as_tensor(np.stack([m.scales for m in members]))  # [K, 8]
        self._layers = self._mlp_layers(self._params)
        # The play path's copies in float64 (see the module's docstring).
        self._params64 = {name: p.double() for name, p in self._params.items()}
        self._buffers64 = {name: b.double() if b.is_floating_point() else b for name, b in buffers.items()}
        self._scales64 = self._scales.double()
        self._layers64 = self._mlp_layers(self._params64)

    def __len__(self) -> int:
        return len(self.members)

    @property
    def names(self) -> list[str]:
        """The agents' names (``learned:FILE``), in order."""
        return [m.name for m in self.members]

    def _mlp_layers(self, params: dict[str, torch.Tensor]) -> list[tuple[torch.Tensor, torch.Tensor] | None] | None:
        """The body as (stacked weight [K, in, out], bias [K, 1, out]) per Linear and None per Tanh, or None
        when the body holds anything else (then ``functional_call`` under ``vmap`` runs it)."""
        body = getattr(self._base, "body", None)
        if type(self._base) is not GaussianHead or not isinstance(body, nn.Sequential):
            return None
        layers: list[tuple[torch.Tensor, torch.Tensor] | None] = []
        for name, module in body.named_children():
            if type(module) is nn.Linear and module.bias is not None:
                weight, bias = params[f"body.{name}.weight"], params[f"body.{name}.bias"]
                layers.append((weight.transpose(1, 2).contiguous(), bias[:, None, :].contiguous()))
            elif type(module) is nn.Tanh:
                layers.append(None)
            else:
                return None
        return layers

    def _rows(self, observations: np.ndarray | torch.Tensor) -> torch.Tensor:
        """The raw observations as [M, 8] (the same for every agent) or [K, M, 8] (each agent's own)."""
        obs = torch.as_tensor(np.asarray(observations, dtype=np.float32))
        k = len(self)
        if (obs.ndim == 2 and obs.shape[1] == OBSERVATION_SIZE) or (
            obs.ndim == 3 and obs.shape[0] == k and obs.shape[2] == OBSERVATION_SIZE
        ):
            return obs
        raise ValueError(
            f"observations must be [M, {OBSERVATION_SIZE}] (the same for every agent) or "
            f"[{k}, M, {OBSERVATION_SIZE}] (each agent's own), got shape {tuple(obs.shape)}"
        )

    @torch.no_grad()
    def actions(self, observations: np.ndarray | torch.Tensor) -> np.ndarray:
        """Mean actions [K, M] for raw observations [K, M, 8] (agent k's own) or [M, 8] (the same for all), in
        float32: the test-drive's path.

        Args:
            observations: raw observations, [K, M, 8] (row k agent k's own) or [M, 8] (the same for every agent).

        Returns:
            [K, M] float32 mean actions tanh(loc), in [-1, 1]: row k is agent k's ``LearnedPartner.actions`` up
                to float rounding.

        Raises:
            ValueError: observations of another shape.
        """
        return self._forward(self._rows(observations), play=False)

    @torch.no_grad()
    def play_actions(self, observations: np.ndarray | torch.Tensor) -> np.ndarray:
        """``actions`` computed in float64 (rounded to float32 at the end): the play path, each action agent k's
        own ``LearnedPartner.act`` whatever the batch.

        Args:
            observations: raw observations, [K, M, 8] (row k agent k's own) or [M, 8] (the same for every agent).

        Returns:
            [K, M] float32 mean actions, in [-1, 1].

        Raises:
            ValueError: observations of another shape.
        """
        return self._forward(self._rows(observations), play=True)

    def _forward(self, obs: torch.Tensor, *, play: bool) -> np.ndarray:
        k, m = len(self), obs.shape[-2]
        out = torch.empty(k, m)
        if play:
            obs, scales, layers, params, buffers = (
                obs.double(), self._scales64[:, None, :], self._layers64, self._params64, self._buffers64
            )  # fmt: skip
        else:
            scales, layers, params, buffers = self._scales[:, None, :], self._layers, self._params, self._buffers
        rows = max(64, CACHE_FLOATS // (k * self.shape.hidden))
        for start in range(0, m, rows):
            block = obs[..., start : start + rows, :]
            h = (block[None] if block.ndim == 2 else block) / scales  # each agent's own scaling, [K, rows, 8]
            if layers is None:
                h = torch.vmap(self._one)(params, buffers, h)
            else:
                for layer in layers:
                    h = h.tanh_() if layer is None else torch.baddbmm(layer[1], h, layer[0])
            out[:, start : start + rows] = torch.tanh(h[..., 0])  # the loc (the log-std is not needed), as float32
        return out.numpy()

    def actions_of(self, observations: np.ndarray, members: np.ndarray | Sequence[int]) -> np.ndarray:
        """Mean actions [W] for W observations [W, 8], row w by agent ``members[w]``: one forward for all, on the
        play path (``play_actions``): row w is agent ``members[w]``'s own ``act``, whatever the other rows.

        Args:
            observations: [W, 8] raw observations, one per world.
            members: W agent indices in [0, K): which agent acts on each row.

        Returns:
            [W] float32 mean actions, in [-1, 1] (empty for W = 0).

        Raises:
            ValueError: observations not [W, 8], a count of indices other than W, or an index outside [0, K).
        """
        obs = np.asarray(observations, dtype=np.float32)
        which = np.asarray(members, dtype=np.int64).reshape(-1)
        if obs.ndim != 2 or obs.shape[1] != OBSERVATION_SIZE or len(which) != len(obs):
            raise ValueError(
                f"actions_of takes observations [W, {OBSERVATION_SIZE}] and W agent indices, "
                f"got shapes {obs.shape} and {which.shape}"
            )
        if len(which) and not ((which >= 0) & (which < len(self))).all():
            raise ValueError(f"agent indices must be in [0, {len(self)}), got {sorted(set(which.tolist()))}")
        if not len(which):
            return np.empty(0, dtype=np.float32)
        # Agent k's rows side by side in row k of a [K, M, 8] block (zeros where it has fewer than M).
        order = np.argsort(which, kind="stable")
        counts = np.bincount(which, minlength=len(self))
        slot = np.empty(len(which), dtype=np.int64)
        slot[order] = np.arange(len(which)) - np.repeat(np.cumsum(counts) - counts, counts)
        padded = np.zeros((len(self), int(counts.max()), OBSERVATION_SIZE), dtype=np.float32)
        padded[which, slot] = obs
        return self.play_actions(padded)[which, slot]

    def _one(self, params: dict[str, torch.Tensor], buffers: dict[str, torch.Tensor], x: torch.Tensor) -> torch.Tensor:
        loc, _ = functional_call(self._base, (params, buffers), (x,))
        return loc
