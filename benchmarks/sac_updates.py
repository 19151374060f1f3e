"""Gradient updates per second of SACLearner.update against a plain-PyTorch SAC v1 update.

Both train the paper's networks (2 x 32 tanh actor, twin Q, V and a Polyak
target of V) on batches of 128 drawn from the same 20,000 stored transitions,
in one process on one thread. The learner is SACLearner (TorchRL's SACLoss as
learner.py configures it), compiled (``SACConfig.compile``, timed) and eager
(timed, for reference); the reference is a hand-written eager SAC v1 step
below: the two Q networks as one stacked-weight ``baddbmm`` network, V's target
from the current Q, Q's target from the Polyak target of V, automatic entropy
tuning (target entropy -1) and one fused Adam. Rounds alternate between them.
Then 1 and 8 compiled learners are updated together (round-robin, one
``update(1)`` each per step, as a trainer calls it per frame). Then the
population section: for K = 1, 8 and 32, K separate compiled SACLearners
updated one after another against a compiled ``trainers.population.PopulationLearner``
of K members (one call updates all K), rounds alternating, in the same
process; "speedup" is the population's aggregate updates per second over
the separate learners'. Prints one JSON object.

    python benchmarks/sac_updates.py [--updates 2000] [--rounds 5] [--agents 8] [--population 1,8,32]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine, pin_to_one_core  # noqa: E402
from tensordict import TensorDict  # noqa: E402

from trainers.config import LEARNERS, SACConfig, named_config  # noqa: E402
from trainers.learner import SACLearner  # noqa: E402
from trainers.population import PopulationLearner  # noqa: E402

OBS, ACT = 8, 1


def transitions(n: int, seed: int) -> TensorDict:
    """Scaled-looking random transitions, the learner's storage layout."""
    g = torch.Generator().manual_seed(seed)
    done = torch.rand(n, 1, generator=g) < 0.005
    return TensorDict(
        {
            "observation": torch.rand(n, OBS, generator=g) * 2 - 1,
            "action": torch.rand(n, ACT, generator=g) * 2 - 1,
            "next": {
                "observation": torch.rand(n, OBS, generator=g) * 2 - 1,
                "reward": torch.randn(n, 1, generator=g),
                "done": done,
                "terminated": done.clone(),
            },
        },
        batch_size=[n],
    )


def _mlp(inputs: int, outputs: int, hidden: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(inputs, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(), nn.Linear(hidden, outputs)
    )


class TwinQ(nn.Module):
    """Two Q(s, a) MLPs as stacked weights: each layer is one baddbmm for both networks."""

    def __init__(self, inputs: int, hidden: int) -> None:
        super().__init__()
        nets = [_mlp(inputs, 1, hidden) for _ in range(2)]  # nn.Linear's initialisation, then stacked
        layers = [[net[i] for net in nets] for i in (0, 2, 4)]
        self.weights = nn.ParameterList([nn.Parameter(torch.stack([m.weight.T for m in ms])) for ms in layers])
        self.biases = nn.ParameterList([nn.Parameter(torch.stack([m.bias[None] for m in ms])) for ms in layers])

    def forward(self, x: torch.Tensor, frozen: bool = False) -> torch.Tensor:  # x [B, in] -> [2, B]
        # frozen: gradients flow to x only (the actor's loss must not train Q).
        h = x.expand(2, *x.shape)
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = torch.baddbmm(b.detach(), h, w.detach()) if frozen else torch.baddbmm(b, h, w)
            if i < 2:
                h = torch.tanh(h)
        return h.squeeze(-1)


class PlainSAC:
    """SAC v1 as in the paper, written directly in PyTorch: the reference for SACLearner's speed."""

    def __init__(self, data: TensorDict, config: SACConfig) -> None:
        h, self.cfg = config.hidden, config
        self.actor, self.q, self.v = _mlp(OBS, 2 * ACT, h), TwinQ(OBS + ACT, h), _mlp(OBS, 1, h)
        self.v_target = _mlp(OBS, 1, h).requires_grad_(False)
        self.v_target.load_state_dict(self.v.state_dict())
        self.log_alpha = nn.Parameter(torch.tensor(float(config.alpha_init)).log())
        params = [*self.actor.parameters(), *self.q.parameters(), *self.v.parameters(), self.log_alpha]
        self.optimizer = torch.optim.Adam(params, lr=config.lr, fused=True)
        self.v_params, self.v_target_params = list(self.v.parameters()), list(self.v_target.parameters())
        # One packed row per transition (obs, action, next obs, reward, not-done): one gather per batch.
        not_done = (~data["next", "terminated"]).float()
        columns = [data["observation"], data["action"], data["next", "observation"], data["next", "reward"], not_done]
        self.rows = torch.cat(columns, dim=-1)

    def update(self) -> None:
        cfg = self.cfg
        batch = self.rows[torch.randint(0, len(self.rows), (cfg.batch_size,))]
        obs, act, nxt, rew, nd = batch.split([OBS, ACT, OBS, 1, 1], dim=-1)
        rew, nd = rew.squeeze(-1), nd.squeeze(-1)
        loc, log_std = self.actor(obs).chunk(2, dim=-1)
        std = log_std.clamp(cfg.log_std_min, cfg.log_std_max).exp()
        u = loc + std * torch.randn_like(loc)
        a = torch.tanh(u)
        # log pi(a|s) of the tanh-squashed Gaussian, tanh's Jacobian in its stable form
        log_pi = (-0.5 * ((u - loc) / std) ** 2 - std.log() - 0.9189385332046727).sum(-1)
        log_pi = log_pi - (2 * (0.6931471805599453 - u - F.softplus(-2 * u))).sum(-1)
        alpha = self.log_alpha.exp()
        q_pi = self.q(torch.cat([obs, a], -1), frozen=True).min(0).values
        with torch.no_grad():
            v_target = q_pi - alpha * log_pi  # V's target from the current Q
            q_target = rew + cfg.gamma * nd * self.v_target(nxt).squeeze(-1)  # Q's from the Polyak target of V
        q_pred = self.q(torch.cat([obs, act], -1))
        loss_q = 0.5 * ((q_pred - q_target) ** 2).mean(-1).sum()
        loss_v = 0.5 * ((self.v(obs).squeeze(-1) - v_target) ** 2).mean()
        loss_actor = (alpha.detach() * log_pi - q_pi).mean()
        loss_alpha = -(self.log_alpha * (log_pi.detach() + cfg.target_entropy)).mean()
        self.optimizer.zero_grad(set_to_none=True)
        (loss_q + loss_v + loss_actor + loss_alpha).backward()
        self.optimizer.step()
        with torch.no_grad():
            torch._foreach_lerp_(self.v_target_params, self.v_params, 1 - cfg.polyak)


def rate(step, n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        step()
    return n / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=2000, help="updates per timed round (compiled and reference)")
    parser.add_argument("--eager-updates", type=int, default=300, help="updates per round of the eager learner")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--agents", type=int, default=8)
    parser.add_argument("--rows", type=int, default=20000, help="transitions in each buffer")
    parser.add_argument("--population", default="1,8,32", help="population sizes K to time ('' for none)")
    parser.add_argument("--skip-single", action="store_true", help="only the population section")
    parser.add_argument("--learners-only", action="store_true", help="only the named learners' section")
    args = parser.parse_args()
    core = pin_to_one_core()
    torch.set_num_threads(1)
    torch.manual_seed(0)

    config = SACConfig()  # the paper's: v1, 2 x 32 tanh, batch 128, whole batch for each Q
    result: dict = {"benchmark": "sac_updates", "batch_size": config.batch_size, "rounds": args.rounds}
    result["learners"] = learners(args)
    if args.learners_only:
        print(json.dumps({**result, "machine": {**machine(), "torch": torch.__version__}}, indent=2))
        return
    if not args.skip_single:
        result.update(single(args, config))
    sizes = [int(k) for k in args.population.split(",") if k.strip()]
    if sizes:
        result["population"] = population(args, config, sizes)
    result.update(
        {"threads": torch.get_num_threads(), "pinned_core": core, "machine": {**machine(), "torch": torch.__version__}}
    )
    print(json.dumps(result, indent=2))


def learners(args: argparse.Namespace, k: int = 10) -> dict:
    """Each named learner's compiled update, alone and as a population of ``k`` (what --population 10 runs),
    rounds alternating between the learners; every ratio is against the paper's learner in the same round."""
    configs = {name: named_config(name, {"compile": True, "buffer_size": args.rows}) for name in LEARNERS}
    alone, together = {}, {}
    for name, cfg in configs.items():
        alone[name] = SACLearner(cfg, seed=0)
        alone[name].add(transitions(args.rows, seed=0))
        alone[name].update(1)  # compiles
        together[name] = PopulationLearner(cfg, seeds=range(k))
        for m in range(k):
            together[name].add(m, transitions(args.rows, seed=m))
        together[name].update(1)
    rates: dict[str, dict[str, list[float]]] = {name: {"alone": [], "population": []} for name in configs}
    for _ in range(args.rounds):
        for name in configs:
            rates[name]["alone"].append(rate(lambda name=name: alone[name].update(1), args.updates))
            steps = max(1, args.updates // k)
            rates[name]["population"].append(k * rate(lambda name=name: together[name].update(1), steps))
    what = (
        f"compiled updates/s of each named learner alone and in a population of {k} (member updates/s); "
        "cost_over_paper: the time per update over the paper's learner's, per round, median"
    )
    out: dict = {"what": what}
    for name in configs:
        out[name] = {}
        for where in ("alone", "population"):
            ratios = [paper / mine for mine, paper in zip(rates[name][where], rates["paper"][where], strict=True)]
            out[name][where] = {"updates_per_s": round(statistics.median(rates[name][where])),
                                "cost_over_paper": round(statistics.median(ratios), 3)}  # fmt: skip
    out["targets"] = {"robust_cost_over_paper_at_most": 1.5}
    return out


def population(args: argparse.Namespace, config: SACConfig, sizes: list[int]) -> dict:
    """K separate compiled learners, one update each in turn, against one compiled population of K."""
    # Every buffer holds exactly its rows (a capacity of 20,000, not the unbounded 1,000,000: 32 learners' worth
    # of preallocated storage would not fit these machines' memory).
    cfg = config.replace(compile=True, buffer_size=args.rows)
    out: dict = {
        "what": "aggregate updates/s: K separate SACLearners (compiled) updated one after another vs one "
        "PopulationLearner (compiled) of K members, rounds alternating",
        "targets": {"speedup_at_8": 5.0, "speedup_at_32": 10.0},
    }
    for k in sizes:
        out[str(k)] = population_of(args, cfg, k)
        print(f"population K={k}: {out[str(k)]}", file=sys.stderr)
    return out


def population_of(args: argparse.Namespace, cfg: SACConfig, k: int) -> dict:
    separate = [SACLearner(cfg, seed=m) for m in range(k)]
    group = PopulationLearner(cfg, seeds=range(k))
    for m, learner in enumerate(separate):
        rows = transitions(args.rows, seed=m)
        learner.add(rows)
        group.add(m, rows)
    t0 = time.perf_counter()
    group.update(1)  # traces (or, for a K after the first, recompiles) the population's update
    warmup_s = time.perf_counter() - t0

    def one_by_one() -> None:
        for learner in separate:
            learner.update(1)

    def together() -> None:
        group.update(1)

    steps = max(5, args.updates // k)
    rate(one_by_one, 5)
    rate(together, 5)
    separate_ups, group_ups = [], []
    for _ in range(args.rounds):
        separate_ups.append(k * rate(one_by_one, steps))
        group_ups.append(k * rate(together, steps))
    ratios = [g / s for g, s in zip(group_ups, separate_ups, strict=True)]
    return {
        "separate_updates_per_s": round(statistics.median(separate_ups)),
        "population_updates_per_s": round(statistics.median(group_ups)),
        "speedup": round(statistics.median(ratios), 2),
        "population_steps_per_s": round(statistics.median(group_ups) / k, 1),
        "population_warmup_s": round(warmup_s, 1),
        "per_round": {"separate": [round(v) for v in separate_ups], "population": [round(v) for v in group_ups]},
    }


def single(args: argparse.Namespace, config: SACConfig) -> dict:
    data = transitions(args.rows, seed=0)
    learner = SACLearner(config.replace(compile=True))
    learner.add(data)
    t0 = time.perf_counter()
    learner.update(1)  # compiles the whole update
    warmup_s = time.perf_counter() - t0
    eager = SACLearner(config)
    eager.add(data)
    plain = PlainSAC(data, config)
    for step in (lambda: learner.update(1), eager.update, plain.update):
        rate(step, 20)

    compiled_ups, eager_ups, plain_ups = [], [], []
    for _ in range(args.rounds):
        compiled_ups.append(rate(lambda: learner.update(1), args.updates))
        plain_ups.append(rate(plain.update, args.updates))
        eager_ups.append(rate(eager.update, args.eager_updates))
    ratios = [c / p for c, p in zip(compiled_ups, plain_ups, strict=True)]

    # Several agents trained together: one process, round-robin, the compiled graph shared by all.
    group = [learner] + [SACLearner(config.replace(compile=True)) for _ in range(args.agents - 1)]
    for i, member in enumerate(group[1:], start=1):
        member.add(transitions(args.rows, seed=i))
        member.update(1)
    per_agent_steps = max(1, args.updates // args.agents)

    def all_agents() -> None:
        for member in group:
            member.update(1)

    together = {1: [], args.agents: []}
    for _ in range(args.rounds):
        together[1].append(rate(lambda: learner.update(1), args.updates))
        together[args.agents].append(args.agents * rate(all_agents, per_agent_steps))

    compiled, reference = statistics.median(compiled_ups), statistics.median(plain_ups)
    return {
        "networks": f"{config.layers} x {config.hidden} tanh, SAC {config.version} with V",
        "updates_per_round": args.updates,
        "learner_updates_per_s": round(compiled),
        "reference_updates_per_s": round(reference),
        "learner_over_reference": round(statistics.median(ratios), 3),
        "learner_eager_updates_per_s": round(statistics.median(eager_ups)),
        "compile_warmup_s": round(warmup_s, 1),
        "agents": {
            "1": {"updates_per_s": round(statistics.median(together[1]))},
            str(args.agents): {
                "updates_per_s": round(statistics.median(together[args.agents])),
                "per_agent_updates_per_s": round(statistics.median(together[args.agents]) / args.agents),
            },
        },
        "per_round": {
            "learner": [round(v) for v in compiled_ups],
            "reference": [round(v) for v in plain_ups],
            "learner_eager": [round(v) for v in eager_ups],
        },
        "targets": {"learner_over_reference": 1.0},
    }


if __name__ == "__main__":
    main()
