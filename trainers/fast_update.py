"""One SAC gradient update as a single ``torch.compile`` graph, for ``SACLearner(config.compile=True)``.

For 2 x 32 networks an update is a few hundred tiny kernels, so its cost is
Python dispatch, and ``torch.compile`` only pays when the whole update (batch
gather, TorchRL's ``SACLoss``, backward, Adam, Polyak update) is one graph.
A plain ``torch.compile`` of ``loss.backward(); optimizer.step(); SoftUpdate.step()``
gives four graphs with eager glue between them (``torch._dynamo.explain``):
``Tensor.backward`` breaks unless ``trace_autograd_ops`` is on,
``Optimizer.step`` and ``zero_grad`` break on purpose (``_use_grad`` calls
``torch._dynamo.graph_break()``), and the fused Adam kernel is
``torch.compiler.disable``-d. So this step

- takes gradients with ``torch.autograd.grad`` under ``trace_autograd_ops``
  (no ``.grad`` fields, nothing to zero),
- applies torch's own functional Adam (``torch.optim.adam.adam``, single-tensor
  form, which inductor fuses) to the optimiser's state tensors, so
  ``optimizer.state_dict()`` stays the one source of truth,
- does SoftUpdate's ``target.lerp_(source, 1 - eps)`` on the same tensors
  SoftUpdate updates,
- gathers the batch from the replay storage by indices drawn outside.

Compiled with ``fallback_random`` (the actor's noise from eager's kernels),
so from the same state and RNG a compiled update gives the eager losses (to
float rounding). One compiled function serves every learner: parameters,
optimiser state and storage are its arguments, and a second learner of the
same configuration reuses the graph. Per-call guard checking is cut to the
tensors and the arguments (``torch_internals.guard_filter``).

Every torch or TorchRL internal this needs is in ``trainers.torch_internals``;
on releases it was not tested with, ``SACLearner`` does not build this step
(``torch_internals.compiled_update_supported``).
"""

from __future__ import annotations

import functools
from typing import Any

import torch
from tensordict import TensorDictBase
from torch.optim.adam import adam as functional_adam
from torchrl.objectives import SACLoss

from trainers import torch_internals

# The order of the values the compiled step returns (SACLearner.update's keys).
LOSS_KEYS = ("loss_actor", "loss_qvalue", "loss_value", "loss_alpha", "alpha", "entropy")


def _update(
    loss: SACLoss,
    storage: TensorDictBase,
    index: torch.Tensor,
    params: list[torch.Tensor],
    exp_avgs: list[torch.Tensor],
    exp_avg_sqs: list[torch.Tensor],
    steps: list[torch.Tensor],
    sources: tuple[int, ...],
    targets: list[torch.Tensor],
    hyper: tuple[float, float, float, float, float],
    key: str,
) -> tuple[torch.Tensor, ...]:
    if not key:
        # Reading `key` makes dynamo guard on its value: one graph per learner configuration (see guard_filter).
        raise ValueError("FusedSACUpdate needs its learner's configuration key")
    lr, beta1, beta2, eps, polyak = hyper
    losses = loss(storage[index])
    total = losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_alpha"]
    if "loss_value" in losses.keys():
        total = total + losses["loss_value"]
    grads = torch.autograd.grad(total, params)
    with torch.no_grad():
        functional_adam(
            params,
            list(grads),
            exp_avgs,
            exp_avg_sqs,
            [],
            steps,
            foreach=False,  # foreach under compile fails on CPU (scalar steps); inductor fuses the loop anyway
            amsgrad=False,
            beta1=beta1,
            beta2=beta2,
            lr=lr,
            weight_decay=0.0,
            eps=eps,
            maximize=False,
        )
        torch_internals.foreach_lerp_(targets, [params[i] for i in sources], 1.0 - polyak)
    return tuple(losses[k].detach() if k in losses.keys() else torch.zeros(()) for k in LOSS_KEYS)


# One compiled function for every learner: parameters, optimiser state and storage are arguments, so a
# second learner with the same configuration reuses the graph instead of recompiling.
@functools.cache
def _compiled() -> Any:
    return torch_internals.compile_update(_update)


class FusedSACUpdate:
    """``SACLoss`` + Adam + Polyak update of one learner, as one compiled call per gradient update."""

    def __init__(self, loss: SACLoss, optimizer: torch.optim.Adam, polyak: float, key: str) -> None:
        """``key`` names everything that shapes the graph besides tensor shapes (the learner's config repr)."""
        (group,) = optimizer.param_groups
        if group["weight_decay"] or group["amsgrad"] or group["maximize"]:
            raise ValueError("FusedSACUpdate implements plain Adam only")
        self.loss, self.optimizer, self.polyak, self.key = loss, optimizer, polyak, key
        # SACLoss creates its target-entropy buffer at first use; create it now so every learner's module
        # looks the same to the compiled graph (its guards on module structure are dropped).
        loss.target_entropy  # noqa: B018
        self.params = list(group["params"])
        # The same (source, target) pairs SoftUpdate moves: every `target_<name>` set of the loss.
        # Sources are given as positions in `params`: passing them again as tensors would alias Adam's inputs.
        position = {id(p): i for i, p in enumerate(self.params)}
        sources, self.targets = [], []
        for name, target in loss.named_children():
            if name.startswith("target_"):
                source = getattr(loss, name[len("target_") :])
                for key in target.keys(True, True):
                    sources.append(position[id(source.get(key))])
                    self.targets.append(target.get(key))
        self.sources = tuple(sources)
        self._traced = False

    def __call__(self, storage: TensorDictBase, index: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """One update on the rows ``index`` of ``storage``; the losses in ``LOSS_KEYS`` order."""
        group = self.optimizer.param_groups[0]
        hyper = (float(group["lr"]), *map(float, group["betas"]), float(group["eps"]), float(self.polyak))
        # Adam creates its state at its first step and load_state_dict replaces it: read it at every call.
        exp_avgs, exp_avg_sqs, steps = torch_internals.adam_state(self.optimizer, self.params)
        args = (self.loss, storage, index, self.params, exp_avgs, exp_avg_sqs, steps, self.sources, self.targets)
        with torch_internals.autograd_tracing():
            if self._traced:
                return _compiled()(*args, hyper, self.key)
            # The first call traces (or finds the graph another learner traced): quiet tensordict's warning there.
            with torch_internals.quiet_tracing_warnings():
                losses = _compiled()(*args, hyper, self.key)
            self._traced = True
            return losses
