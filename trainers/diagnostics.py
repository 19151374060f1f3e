"""What a SAC learner is doing, measured without changing what it does: ``probe`` and ``CollapseWatch``.

``probe(learner, bounds)`` reads a learner's networks on fixed rows of its own
buffer (evenly spaced, no random draw) and gives the numbers that show a run
going wrong: its value estimates against the returns the task can give, the
temporal-difference error, alpha and the policy's entropy, how saturated the
actor's tanh is, gradient norms, and what the buffer holds. It draws its one
random input (the noise of a sampled action) from a generator of its own, works
on detached copies of the weights, and leaves torch's global RNG, the learner's
generator and its compiled update alone, so a run probed is the run unprobed to
the bit (``tests/test_diagnostics.py``).

``CollapseWatch`` turns a run's probes and tests into plain warnings while it
runs: value estimates outside the possible returns (divergence), an actor
whose mean action sits at the end of its range everywhere (saturation), alpha
swinging through a long offline phase (oscillation: the signature of the
paper's learner's failed pre-trainings, docs/training.md#why-runs-fail), a
buffer that holds no frame at the goal after many frames (nothing to learn the
goal from), and a test that falls from a pass to a failure.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import torch

from trainers.stacked import stacked_gaussian, stacked_mlp, tanh_normal_sample, twin_q

if TYPE_CHECKING:
    from trainers.learner import SACLearner

# Rows of the buffer a probe reads (all of them when it holds fewer).
PROBE_ROWS = 512
# The probe's own noise: a fixed seed, so two probes of the same weights give the same numbers.
PROBE_SEED = 1234
# |tanh(loc)| above this is a saturated mean action (the actor's tanh at the end of its range).
SATURATED = 0.99
LOG_2 = math.log(2.0)


@dataclasses.dataclass(frozen=True)
class ReturnBounds:
    """The discounted returns the task can give, in the learner's (scaled) reward units.

    Every return is a discounted run of step rewards, ended or not by the goal's:
    ``(1 - gamma^T) * step / (1 - gamma) + gamma^T * goal``, a mix of
    ``step / (1 - gamma)`` (never ending, as a bootstrapped truncation counts
    it) and ``goal`` (at once). A value estimate outside them is divergence.

    Attributes:
        low: the lowest return, in scaled reward units.
        high: the highest return, in scaled reward units (infinite for gamma 1 and positive step rewards).
    """

    low: float
    high: float

    @classmethod
    def of(cls, *, step_reward: float, goal_reward: float, reward_scale: float, gamma: float) -> ReturnBounds:
        """The bounds for a task's rewards (``MazeConfig.step_reward``, ``goal_reward``) and a learner's settings.

        Args:
            step_reward: the reward of every frame short of the goal.
            goal_reward: the reward of the frame that reaches the goal.
            reward_scale: what the learner multiplies every reward by (``SACConfig.reward_scale``).
            gamma: the discount per frame, in [0, 1].

        Returns:
            The bounds: between ``goal_reward x reward_scale`` and ``step / (1 - gamma)``, the scaled step reward
                forever (for gamma 1: infinite, of the step reward's sign, or 0).
        """
        goal = goal_reward * reward_scale
        step = step_reward * reward_scale
        # gamma 1: a trial that never ends sums its step rewards without bound (of their sign), or to 0.
        forever = step / (1.0 - gamma) if gamma < 1.0 else math.copysign(math.inf, step) if step else 0.0
        return cls(min(goal, forever), max(goal, forever))

    def soft(self, *, alpha: float, entropy: float, gamma: float) -> ReturnBounds:
        """The bounds of SAC's soft values, which add ``alpha`` x the policy's entropy at every frame.

        A tanh-squashed action in [-1, 1] has at most log 2 nats (the uniform), so the entropy adds at most
        ``alpha log 2 / (1 - gamma)``; it can be negative without bound, so the low end takes the policy's
        entropy as probed (when negative) for every frame.
        """
        horizon = 1.0 / (1.0 - gamma) if gamma < 1.0 else float("inf")
        return ReturnBounds(self.low + alpha * min(entropy, 0.0) * horizon, self.high + alpha * LOG_2 * horizon)

    @property
    def span(self) -> float:
        """``high - low``."""
        return self.high - self.low

    def excess(self, values: torch.Tensor) -> torch.Tensor:
        """How far each value lies outside the bounds (0 inside)."""
        return (values - self.high).clamp(min=0) + (self.low - values).clamp(min=0)


def bounds_for(learner: SACLearner, *, step_reward: float, goal_reward: float) -> ReturnBounds:
    """``ReturnBounds.of`` the task's rewards and the learner's ``reward_scale`` and ``gamma``."""
    cfg = learner.config
    return ReturnBounds.of(
        step_reward=step_reward, goal_reward=goal_reward, reward_scale=cfg.reward_scale, gamma=cfg.gamma
    )


def _weights(state: dict[str, torch.Tensor], prefix: str) -> list[torch.Tensor]:
    # SACLoss's state lists each network's layers in order, weight then bias: what trainers.stacked.stacked_mlp takes.
    return [value.detach().clone() for key, value in state.items() if key.startswith(prefix)]


def _rows(learner: SACLearner) -> dict[str, torch.Tensor] | None:
    n = len(learner.buffer)
    if n == 0:
        return None
    # Evenly spaced rows of the storage, the same for every probe of the same buffer: no draw.
    index = torch.linspace(0, n - 1, min(n, PROBE_ROWS)).round().long()
    data = learner.buffer.storage[index]
    return {
        "obs": data["observation"].float(),
        "act": data["action"].float(),
        "next": data["next", "observation"].float(),
        "reward": data["next", "reward"].float().reshape(-1),
        "terminated": data["next", "terminated"].float().reshape(-1),
    }


def probe(learner: SACLearner, bounds: ReturnBounds) -> dict[str, float]:
    """The learner's numbers on fixed rows of its buffer (``{}`` while it is empty); see the module's doc.

    Args:
        learner: the learner to read; its weights, buffer, generators and compiled update are left as they were.
        bounds: the returns the task can give (``bounds_for``).

    Returns:
        Floats by name: the critics' estimates (``q_mean``, ``q_max``, ``q_min``, ``v_mean``, ``v_target_mean``,
            ``q_policy_mean``), the soft returns' bounds (``return_low``, ``return_high``), the share of estimates
            outside them (``out_of_bounds``) and the largest excess as a share of ``bounds``' span (``excess``), the
            RMS temporal-difference error (``td_error``), ``alpha``, ``entropy`` (nats), the mean ``log_std``, the
            share of saturated mean actions (``saturation``) and the mean |mean action| (``mean_action_abs``), the
            gradient norms (``grad_norm_q``, ``grad_norm_actor``), and the buffer's ``buffer_size``,
            ``buffer_goal_share`` (the share of stored frames that reached the goal) and
            ``updates_per_transition``; ``{}`` for an empty buffer.
    """
    rows = _rows(learner)
    if rows is None:
        return {}
    state = learner.loss.state_dict()
    cfg = learner.config
    actor = [t.unsqueeze(0) for t in _weights(state, "actor_network_params.")]
    q = [t.unsqueeze(0) for t in _weights(state, "qvalue_network_params.")]
    v1 = any(key.startswith("value_network_params.") for key in state)
    obs, act, nxt = rows["obs"].unsqueeze(0), rows["act"].unsqueeze(0), rows["next"].unsqueeze(0)
    n = obs.shape[1]
    log_alpha = float(state["log_alpha"])
    alpha = torch.tensor(log_alpha).exp()
    noise = torch.randn((1, n, 1), generator=torch.Generator().manual_seed(PROBE_SEED))
    not_terminated = 1.0 - rows["terminated"]
    actor_p = [t.requires_grad_(True) for t in actor]
    q_p = [t.requires_grad_(True) for t in q]

    loc, scale = stacked_gaussian(obs, actor_p, (cfg.log_std_min, cfg.log_std_max))
    with torch.no_grad():
        mean_action = torch.tanh(loc)
        q_mean_action = twin_q(obs, mean_action, [t.detach() for t in q]).min(1)[0].reshape(-1)
        if v1:
            value = stacked_mlp(obs, [t.unsqueeze(0) for t in _weights(state, "value_network_params.")]).reshape(-1)
            next_value = stacked_mlp(nxt, [t.unsqueeze(0) for t in _weights(state, "target_value_network_params.")])
            next_value = next_value.reshape(-1)
        else:
            value = q_mean_action
            target_q = [t.unsqueeze(0) for t in _weights(state, "target_qvalue_network_params.")]
            next_loc, _ = stacked_gaussian(nxt, [t.detach() for t in actor], (cfg.log_std_min, cfg.log_std_max))
            next_value = twin_q(nxt, torch.tanh(next_loc), target_q).min(1)[0].reshape(-1)
        target = rows["reward"] + cfg.gamma * not_terminated * next_value
    q_data = twin_q(obs, act, q_p)  # [1, 2, n]
    td = q_data - target.reshape(1, 1, -1)
    grad_q = torch.autograd.grad((td**2).mean(), q_p)
    action, log_prob = tanh_normal_sample(loc, scale, noise)
    loss_actor = (alpha * log_prob - twin_q(obs, action, [t.detach() for t in q]).min(1)[0]).mean()
    grad_actor = torch.autograd.grad(loss_actor, actor_p)

    with torch.no_grad():
        q_all = q_data.detach().reshape(-1)
        estimates = torch.cat([q_all, value, next_value])
        entropy = float(-log_prob.detach().mean())
        soft = bounds.soft(alpha=float(alpha), entropy=entropy, gamma=cfg.gamma)
        saturated = (mean_action.abs() > SATURATED).float().mean()
        stored = learner.buffer.storage[: len(learner.buffer)]
        return {
            "q_mean": float(q_all.mean()),
            "q_max": float(q_all.max()),
            "q_min": float(q_all.min()),
            "v_mean": float(value.mean()),
            "v_target_mean": float(next_value.mean()),
            "q_policy_mean": float(q_mean_action.mean()),
            # The share of estimates (Q, V, target V) outside the soft values the task can give, and the largest
            # excess as a share of the task's returns' span.
            "return_low": soft.low,
            "return_high": soft.high,
            "out_of_bounds": float((soft.excess(estimates) > 0).float().mean()),
            "excess": float(soft.excess(estimates).max() / bounds.span),
            "td_error": float(td.detach().pow(2).mean().sqrt()),
            "alpha": float(alpha),
            "entropy": entropy,
            "log_std": float(scale.detach().log().mean()),
            "saturation": float(saturated),
            "mean_action_abs": float(mean_action.abs().mean()),
            "grad_norm_q": float(torch.linalg.vector_norm(torch.cat([g.reshape(-1) for g in grad_q]))),
            "grad_norm_actor": float(torch.linalg.vector_norm(torch.cat([g.reshape(-1) for g in grad_actor]))),
            "buffer_size": float(len(learner.buffer)),
            # A trial ends (terminates) only at the goal: the share of stored frames that reached it (all rows).
            "buffer_goal_share": float(stored["next", "terminated"].float().mean()),
            "updates_per_transition": float(learner.updates / max(len(learner.buffer), 1)),
        }


@dataclasses.dataclass
class CollapseWatch:
    """Says, once per kind, when a run shows the signature of collapse; ``warnings`` keeps what it said.

    Attributes:
        excess: value estimates beyond the possible returns by more than this share of their span are divergence.
        saturation: a share of probed states above this whose mean action is at the end of the range is
            saturation.
        pass_rate: a test's success rate at or above this is a pass.
        fail_rate: a test at or below this success rate after a pass is a collapse.
        blind: frames stored, none at the goal, after which the buffer has nothing to learn the goal from.
        swing: alpha's coefficient of variation over an offline phase's probes from the ``settle``-th on above
            this is oscillation, judged once ``settle + 5`` probes are in.
        settle: how many of an offline phase's first probes are left out of the swing.
        warnings: what it said, in order: each a dict of ``kind``, ``updates`` and ``text``.
    """

    excess: float = 0.25
    saturation: float = 0.95
    pass_rate: float = 0.8
    fail_rate: float = 0.5
    blind: int = 1000
    swing: float = 0.35
    settle: int = 10
    warnings: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    _best_test: float = -1.0
    _phase: Any = None
    _alphas: list[float] = dataclasses.field(default_factory=list)

    def _say(self, kind: str, text: str, updates: int) -> str | None:
        if any(w["kind"] == kind for w in self.warnings):
            return None
        self.warnings.append({"kind": kind, "updates": updates, "text": text})
        return text

    def on_probe(self, numbers: dict[str, float], updates: int, phase: Any = None) -> list[str]:
        """Judge one probe; ``phase`` names the offline phase it was taken in (None: not in one).

        Args:
            numbers: what ``probe`` gave.
            updates: the learner's update count when it was probed.
            phase: any value naming the offline phase (a new value starts a new phase); None outside one.

        Returns:
            The texts of the warnings said now, each kind once per watch (the kinds: ``no_goal``,
                ``oscillation``, ``divergence``, ``saturation``).
        """
        said = []
        if numbers.get("buffer_size", 0.0) >= self.blind and numbers.get("buffer_goal_share", 1.0) == 0.0:
            said.append(
                self._say(
                    "no_goal",
                    f"none of the {numbers['buffer_size']:.0f} frames stored reached the goal (after {updates} "
                    "updates): with a reward of -1 everywhere there is nothing to learn the goal from",
                    updates,
                )
            )
        if phase is not None and "alpha" in numbers:
            if phase != self._phase:
                self._phase, self._alphas = phase, []
            self._alphas.append(float(numbers["alpha"]))
            late = self._alphas[self.settle :]
            if len(late) >= 5:
                spread = statistics.stdev(late) / statistics.fmean(late)
                if spread > self.swing:
                    said.append(
                        self._say(
                            "oscillation",
                            f"alpha swings by {spread:.0%} of its mean through the offline phase (after {updates} "
                            "updates): the values swing with it, and a test lands on a random phase of the swing",
                            updates,
                        )
                    )
        if numbers.get("excess", 0.0) > self.excess:
            said.append(
                self._say(
                    "divergence",
                    f"value estimates {numbers['excess']:.0%} of the possible returns' span beyond them "
                    f"(Q {numbers['q_min']:.2f}..{numbers['q_max']:.2f}) after {updates} updates: "
                    "the critics are diverging",
                    updates,
                )
            )
        if numbers.get("saturation", 0.0) > self.saturation:
            said.append(
                self._say(
                    "saturation",
                    f"the actor's mean action is at the end of its range in {numbers['saturation']:.0%} of the "
                    f"probed states after {updates} updates: the policy has saturated",
                    updates,
                )
            )
        return [s for s in said if s]

    def on_test(self, success_rate: float, updates: int) -> list[str]:
        """Judge one test: a fall to ``fail_rate`` or below after a pass is ``test_collapse``.

        Args:
            success_rate: the test's share of trials that reached the goal, in [0, 1].
            updates: the learner's update count at the test.

        Returns:
            The texts of the warnings said now (at most one, and once per watch).
        """
        said = []
        if self._best_test >= self.pass_rate and success_rate <= self.fail_rate:
            said.append(
                self._say(
                    "test_collapse",
                    f"a test fell to {success_rate:.0%} after one reached {self._best_test:.0%} "
                    f"(after {updates} updates): the learner has collapsed",
                    updates,
                )
            )
        self._best_test = max(self._best_test, success_rate)
        return [s for s in said if s]

    def state(self) -> dict[str, Any]:
        """What it has seen and said, as plain data, for a checkpoint (``load`` takes it)."""
        return {"warnings": list(self.warnings), "best_test": self._best_test, "phase": self._phase,
                "alphas": list(self._alphas)}  # fmt: skip

    def load(self, state: dict[str, Any]) -> None:
        """Go on from ``state``, a ``state()``."""
        self.warnings = list(state.get("warnings", []))
        self._best_test = float(state.get("best_test", -1.0))
        self._phase, self._alphas = state.get("phase"), list(state.get("alphas", []))


def signatures(warnings: Sequence[dict[str, Any]]) -> list[str]:
    """The kinds of collapse a run's warnings name, in the order they were first said."""
    return [w["kind"] for w in warnings]
