"""The matmul floor of one SAC member-update, and the population learner as a fraction of it.

One eager update of a ``PopulationLearner`` of K members (the paper's learner: SAC v1, 2 x 32 tanh networks,
batch 128) runs under a dispatch mode that records every matrix product it makes (``mm``, ``addmm``, ``bmm``,
``baddbmm``: forward and backward) with its shapes, and under torch's ``FlopCounterMode``. Then, on one pinned
core and one thread, in alternating rounds:

- ``floor``: those matrix products alone, replayed back to back on tensors of the same shapes (no autograd, no
  Python between them but the loop's): the least time the update's arithmetic can take here;
- ``learner``: the compiled ``PopulationLearner.update(1)`` (``SACConfig.compile``), what training runs;
- ``peak``: one large square matmul, for what this core reaches when shapes are not the limit.

Then torch's profiler splits the learner's update into its matrix products, the compiled graph's own fused
kernels, and the rest (the profiler's own cost makes that update slower than the timed one).

Prints JSON: the FLOPs of one member-update, the products' shapes, seconds and GFLOP/s of each per
member-update, and ``learner_over_floor`` = floor time / learner time (issue 29's target: at least 0.6).

    python benchmarks/update_floor.py [--members 1 8] [--updates 400] [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from pathlib import Path

import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine, pin_to_one_core  # noqa: E402
from sac_updates import rate, transitions  # noqa: E402

from trainers.config import SACConfig  # noqa: E402
from trainers.population import PopulationLearner  # noqa: E402

MATMULS = {"mm", "addmm", "bmm", "baddbmm"}


class Products(TorchDispatchMode):
    """Records each matrix product's op and argument shapes."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[tuple[str, tuple[tuple[int, ...], ...]]] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):  # noqa: ANN001, ANN204
        name = func.overloadpacket.__name__
        if name in MATMULS:
            shapes = tuple(tuple(a.shape) for a in args if isinstance(a, torch.Tensor))
            self.calls.append((name, shapes))
        return func(*args, **(kwargs or {}))


def population(k: int, compile_: bool, rows: int) -> PopulationLearner:
    learner = PopulationLearner(SACConfig(compile=compile_, buffer_size=rows), seeds=range(k))
    for m in range(k):
        learner.add(m, transitions(rows, seed=m))
    learner.update(1)  # compiles, when compiled
    return learner


def replay(calls: list[tuple[str, tuple[tuple[int, ...], ...]]]):  # noqa: ANN201
    """A function running the recorded products on fresh tensors of their shapes, in their order."""
    ops = {"mm": torch.mm, "addmm": torch.addmm, "bmm": torch.bmm, "baddbmm": torch.baddbmm}
    prepared = [(ops[name], [torch.randn(shape) for shape in shapes]) for name, shapes in calls]

    def run() -> None:
        for op, tensors in prepared:
            op(*tensors)

    return run


def breakdown(learner: PopulationLearner, n: int) -> dict[str, float]:
    """Where the compiled update's time goes, from torch's profiler over ``n`` updates: seconds per update in its
    matrix products, in the compiled graph's own code (Inductor's fused kernels: every elementwise op, the
    reductions, Adam), and in the rest (Dynamo's guard, the wrappers, the draws of random numbers)."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        began = time.perf_counter()
        for _ in range(n):
            learner.update(1)
        wall = time.perf_counter() - began
    events = prof.key_averages()
    products = sum(e.self_cpu_time_total for e in events if e.key.removeprefix("aten::") in MATMULS) / 1e6
    graph = sum(e.self_cpu_time_total for e in events if e.key.startswith("## Call CompiledFxGraph")) / 1e6
    return {"matmuls_s": products / n, "fused_kernels_s": graph / n, "rest_s": (wall - products - graph) / n,
            "profiled_s": wall / n}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--members", type=int, nargs="+", default=[1, 8], help="population sizes K")
    parser.add_argument("--updates", type=int, default=400, help="population updates per timed round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--rows", type=int, default=20000, help="transitions in each member's buffer")
    args = parser.parse_args()
    core = pin_to_one_core()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    big = torch.randn(512, 512)
    peak_s = min(1 / rate(lambda: torch.mm(big, big), 50) for _ in range(args.rounds))
    results = []
    for k in args.members:
        eager = population(k, False, args.rows)
        products, flops = Products(), FlopCounterMode(display=False)
        with flops, products:
            eager.update(1)
        floor_step = replay(products.calls)
        learner = population(k, True, args.rows)
        floor, trained = [], []
        for _ in range(args.rounds):
            floor.append(1 / rate(floor_step, args.updates))
            trained.append(1 / rate(lambda learner=learner: learner.update(1), args.updates))
        floor_s, learner_s = min(floor) / k, min(trained) / k  # the best round of each: both at the machine's best
        where = {key: value / k for key, value in breakdown(learner, args.updates).items()}
        member_flops = flops.get_total_flops() / k
        results.append(
            {
                "members": k,
                "flops_per_member_update": member_flops,
                "products_per_update": dict(Counter(f"{name}{list(shapes)}" for name, shapes in products.calls)),
                "floor_s_per_member_update": floor_s,
                "learner_s_per_member_update": learner_s,
                "floor_gflops": round(member_flops / floor_s / 1e9, 2),
                "learner_gflops": round(member_flops / learner_s / 1e9, 2),
                "learner_over_floor": round(floor_s / learner_s, 3),
                "learner_per_member_update_under_the_profiler": {key: round(v, 6) for key, v in where.items()},
            }
        )
        print(json.dumps({key: v for key, v in results[-1].items() if key != "products_per_update"}), flush=True)
    peak_gflops = round(2 * 512**3 / peak_s / 1e9, 2)
    print(json.dumps({"benchmark": "update_floor", "peak_gflops_512": peak_gflops, "pinned_core": core,
                      "results": results, "machine": {**machine(), "torch": torch.__version__}}))  # fmt: skip


if __name__ == "__main__":
    main()
