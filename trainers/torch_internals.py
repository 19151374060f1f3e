"""Every private torch, TorchRL and tensordict detail the compiled SAC update relies on, behind one door.

``trainers.fast_update`` (``SACConfig(compile=True)``) is fast because it
reaches below the public APIs. Each such reach is a function here, so a new
torch or TorchRL release breaks one file, and the check below turns the
compiled update off on any release it was not tested with:

``TESTED`` are the releases this module was written and tested against. At
import, ``UNTESTED`` records which installed releases differ (the local
suffix such as ``+cpu`` or ``+cu126`` is ignored; anything else, a patch
release, a release candidate or a nightly, counts as different). Then
``compiled_update_supported()`` is False, warns once per process
(``RuntimeWarning``, naming the versions found and tested), and
``SACLearner`` runs the eager update: same results, about 6 times slower.

The private uses, and why:

- ``autograd_tracing()``: ``torch._dynamo.config.patch(trace_autograd_ops=True)``.
  Without it dynamo breaks the graph at ``torch.autograd.grad``; no public
  switch exists (``torch.compiler.config`` has none).
- ``compile_update()``: ``torch.compile`` options ``fallback_random`` and
  ``size_asserts`` are ``torch._inductor.config`` names (the actor's noise
  from eager's kernels, so compiled and eager updates agree; no per-call
  shape asserts), and ``guard_filter_fn`` gets ``guard_filter``.
- ``guard_filter()``: composes the public ``torch.compiler.skip_guard_on_*_unsafe``
  filters but keeps the tensor guards by their kind names (``TENSOR_MATCH``,
  ``DUPLICATE_INPUT``, ``NO_TENSOR_ALIASING``), which are dynamo internals.
- ``static_shapes()``: ``torch._dynamo.config.automatic_dynamic_shapes``
  off, and ``mark_dynamic()``: ``torch._dynamo.mark_dynamic``, for the
  population's update: a graph per member count, one for every storage size.
- ``quiet_tracing_warnings()``: tensordict reads the deprecated
  ``torch._dynamo.config.inline_inbuilt_nn_modules`` while dynamo traces
  ``TensorDictParams``, and torch 2.13 answers with a ``FutureWarning`` that
  says nothing about coplay's use: silenced around the calls that may trace,
  never with a global filter.
- ``foreach_lerp_()``: ``torch._foreach_lerp_``, SoftUpdate's Polyak update of
  every target tensor as one op (inductor fuses it).
- ``adam_state()``: the layout of ``torch.optim.Adam``'s per-parameter state
  (a float32 scalar ``step`` tensor, ``exp_avg``, ``exp_avg_sq``), created as
  ``Adam._init_group`` creates it before the first step, so torch's
  functional ``torch.optim.adam.adam`` updates the optimiser's own tensors.
- ``storage_rows()``: ``LazyTensorStorage._storage``, the storage's
  preallocated TensorDict (capacity rows). The public ``storage.get`` /
  ``storage[index]`` slice to the filled length first: passed to the
  compiled graph, that view's shape changes as the buffer grows (a
  recompile), and gathering eagerly instead costs about 6 % of an update.
- ``writer_cursor()`` / ``writer_state()``: the keys (``_cursor``,
  ``_write_count``) of ``RoundRobinWriter.state_dict()``, the format
  ``SACLearner.state_dict`` keeps and ``SACTrainer.set_buffer_size`` rewrites.
  The public ``ReplayBuffer.write_count`` has the count, nothing has the cursor.

Everything else touches the buffer through public APIs (``extend``,
``sample``, ``len``, ``buffer[:n]``, ``empty``, the writer's ``state_dict``).
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import torch
import torchrl
from tensordict import TensorDictBase
from torchrl.data import LazyTensorStorage

# The releases the compiled update was tested with (pyproject.toml pins the same).
TESTED = {"torch": "2.13.0", "torchrl": "0.14.1"}


def release(version: str) -> str:
    """``version`` without its local suffix: "2.13.0+cpu" -> "2.13.0"."""
    return version.split("+", 1)[0]


def untested(found: Mapping[str, str]) -> dict[str, str]:
    """The entries of ``found`` (package -> version) whose release is not the one in ``TESTED``."""
    return {name: version for name, version in found.items() if release(version) != TESTED.get(name)}


FOUND = {"torch": torch.__version__, "torchrl": torchrl.__version__}
# Checked once, at import; compiled_update_supported() only reads it.
UNTESTED = untested(FOUND)
_warned = False


def compiled_update_supported() -> bool:
    """Whether the compiled update may run here; False (and a warning, once per process) on untested releases."""
    global _warned
    if not UNTESTED:
        return True
    if not _warned:
        _warned = True
        found = ", ".join(f"{name} {version}" for name, version in FOUND.items())
        tested = ", ".join(f"{name} {version}" for name, version in TESTED.items())
        warnings.warn(
            f"SACConfig(compile=True): the compiled update relies on torch and TorchRL internals and was tested "
            f"with {tested}; found {found}. Running the eager update instead (the same results, slower).",
            RuntimeWarning,
            stacklevel=3,
        )
    return False


# -- compiling --------------------------------------------------------------------------------------
# Guard kinds on tensors (shape, dtype, strides, aliasing): always kept, wherever the tensor lives.
_TENSOR_GUARDS = {"TENSOR_MATCH", "DUPLICATE_INPUT", "NO_TENSOR_ALIASING"}


def guard_filter(entries: Sequence[Any]) -> list[bool]:
    """Keep the guards on tensors and on the arguments; drop those on globals and inside nn.Modules.

    Dynamo installs about 6,000 guards on the update, nearly all on module
    structure (TensorDictParams internals, hooks dicts) and on library globals
    (distribution constraints, TensorDict class attributes); checking them
    took about a third of each update. A learner's modules never change after
    construction, and whatever differs between two learners' configurations
    is caught by the update's ``key`` argument (the config's repr) or by the
    tensor guards (shapes), so those guards only cost time.
    """
    not_global = torch.compiler.skip_guard_on_globals_unsafe(entries)
    not_in_module = torch.compiler.skip_guard_on_all_nn_modules_unsafe(entries)
    return [
        entry.guard_type in _TENSOR_GUARDS or (g and m)
        for entry, g, m in zip(entries, not_global, not_in_module, strict=True)
    ]


def compile_update(update: Callable[..., Any]) -> Callable[..., Any]:
    """``torch.compile(update)`` with eager's random kernels, no size asserts and ``guard_filter``."""
    # fallback_random: sample the actor's noise with eager's kernels, so compiled and eager updates agree.
    return torch.compile(
        update, options={"fallback_random": True, "size_asserts": False, "guard_filter_fn": guard_filter}
    )


def static_shapes() -> contextlib.AbstractContextManager[Any]:
    """Within this block dynamo keeps shapes static unless marked (``mark_dynamic``), even after a recompile.

    By default a second shape makes dynamo recompile with that dimension
    symbolic; for the population's update (``trainers.population``) a
    symbolic member count made every update 2 to 3 times slower than a graph
    for that count, so only the storage's row count is marked dynamic there.
    """
    return torch._dynamo.config.patch(automatic_dynamic_shapes=False)


def mark_dynamic(tensor: torch.Tensor, dim: int) -> None:
    """Compile graphs for ``tensor`` with dimension ``dim`` symbolic (``torch._dynamo.mark_dynamic``)."""
    torch._dynamo.mark_dynamic(tensor, dim)


def autograd_tracing() -> contextlib.AbstractContextManager[Any]:
    """Let dynamo trace ``torch.autograd.grad`` into the graph instead of breaking it there."""
    return torch._dynamo.config.patch(trace_autograd_ops=True)


@contextlib.contextmanager
def quiet_tracing_warnings() -> Iterator[None]:
    """Silence, for this block only, tensordict's read of a dynamo flag torch 2.13 deprecated."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*inline_inbuilt_nn_modules", category=FutureWarning)
        yield


# -- inside the graph -------------------------------------------------------------------------------
def foreach_lerp_(targets: list[torch.Tensor], sources: list[torch.Tensor], weight: float) -> None:
    """``target.lerp_(source, weight)`` for every pair, as one op."""
    torch._foreach_lerp_(targets, sources, weight)


def adam_state(
    optimizer: torch.optim.Adam, params: Sequence[torch.Tensor]
) -> tuple[list[torch.Tensor], list[torch.Tensor], list[torch.Tensor]]:
    """``optimizer``'s (exp_avgs, exp_avg_sqs, steps) for ``params``, created as Adam's first step would."""
    state = optimizer.state
    for p in params:
        if not state[p]:
            # As Adam._init_group does (fused or not: a float32 step tensor beside the parameter).
            state[p].update(
                step=torch.tensor(0.0, dtype=torch.float32),
                exp_avg=torch.zeros_like(p, memory_format=torch.preserve_format),
                exp_avg_sq=torch.zeros_like(p, memory_format=torch.preserve_format),
            )
    states = [state[p] for p in params]
    return [s["exp_avg"] for s in states], [s["exp_avg_sq"] for s in states], [s["step"] for s in states]


# -- the replay buffer ------------------------------------------------------------------------------
def storage_rows(storage: Any) -> TensorDictBase:
    """The preallocated TensorDict behind a filled ``LazyTensorStorage``: all its capacity, not only the rows filled."""
    if not isinstance(storage, LazyTensorStorage) or not storage.initialized:
        raise TypeError(f"the compiled update needs an initialised LazyTensorStorage, got {type(storage).__name__}")
    rows = storage._storage
    if not isinstance(rows, TensorDictBase):
        raise TypeError(f"the compiled update needs a TensorDict storage, got {type(rows).__name__}")
    return rows


def writer_cursor(state: Mapping[str, Any]) -> int:
    """The next row a round-robin writer overwrites, from its ``state_dict()``."""
    return int(state.get("_cursor", 0))


def writer_state(cursor: int, write_count: int) -> dict[str, Any]:
    """A ``RoundRobinWriter.state_dict()`` with this cursor and write count."""
    return {"_cursor": cursor, "_write_count": write_count}
