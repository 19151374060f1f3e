"""``coplay evaluate`` as functions: any agent, in one seat, against every partner of a held-out suite.

An agent is a partner spec (``scripted:expert``, ``learned:runs/pilot/agent-tilt_x.pt``) or, for a policy
written with another library, ``module:callable`` (``mypkg.policies:act``, ``policies.py:make_agent``): a
function from an observation to an action, a ``Partner``, or a factory returning one. Every member of the
suite that fills the other seat plays the same seeded trials with the agent (the suite's seed: the same starts
and partner seeds for every agent, so two evaluations compare trial by trial), each with a fresh partner and a
fresh agent (a Partner object named by module:callable is the one object, reset each trial).
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from coplay.core.config import MazeConfig
from coplay.core.errors import ConfigError
from coplay.env import check_seat, other_seat
from coplay.play.partner import Partner, PartnerBase, PartnerDescription

__all__ = ["Evaluation", "MemberResult", "PolicyPartner", "evaluate", "load_agent"]

# What a factory may be handed, by keyword, where it takes it.
FACTORY_KEYWORDS = ("seat", "config")
PARTNER_ATTRIBUTES = ("name", "reset", "act")


def _lacks(candidate: Any) -> list[str]:
    return [name for name in PARTNER_ATTRIBUTES if not hasattr(candidate, name)]


class PolicyPartner(PartnerBase):
    """A function from an observation to an action, as a partner; every action it returns is checked.

    A policy (a hand-written rule, or a model wrapped to return the action alone: ``lambda obs:
    model.predict(obs, deterministic=True)[0]`` for Stable-Baselines3, ``lambda obs:
    module(torch.as_tensor(obs)).detach().numpy()`` for a torch module) gets the seat's observation, 8 floats
    (``coplay.physics.STATE_NAMES``), and must return an array of shape (1,): a NaN or a wrong shape stops the
    evaluation with a ``ConfigError`` (a ValueError) naming the agent, never reaching the tray as a silent zero.

    Args:
        policy: observation (8 float32s) -> action, an array of shape (1,) (or anything numpy makes one of).
        name: the agent's name, for messages and recordings.
    """

    def __init__(self, policy: Callable[[np.ndarray], Any], name: str) -> None:
        self.policy, self.name = policy, name
        self.seat: str | None = None

    def reset(self, seat: str, *, seed: int | None = None) -> None:
        self.seat = seat

    def act(self, observation: np.ndarray) -> np.ndarray:
        """The policy's action for ``observation`` (given a copy, as float32), checked.

        Raises:
            ConfigError: a returned value that is not numbers, not of shape (1,), or not finite.
        """
        returned = self.policy(np.array(observation, dtype=np.float32))
        try:
            action = np.asarray(returned, dtype=np.float32)
        except (TypeError, ValueError):
            raise ConfigError(f"agent {self.name}: the policy returned {returned!r}, not an action") from None
        if action.shape != (1,):
            raise ConfigError(
                f"agent {self.name}: the policy returned an action of shape {action.shape}; "
                "it must be an array of shape (1,) in [-1, 1], as np.array([a])"
            )
        if not np.isfinite(action).all():
            raise ConfigError(f"agent {self.name}: the policy returned {action.tolist()}; actions must be finite")
        return action

    def describe(self) -> PartnerDescription:
        return {"kind": "policy", "name": self.name}


def _import(module: str, spec: str) -> Any:
    """The module named ``module``, or loaded from the .py file of that path; ConfigError naming it otherwise."""
    if module.endswith(".py") or "/" in module or "\\" in module:
        path = Path(module)
        if not path.is_file():
            raise ConfigError(f"agent {spec!r}: no such Python file {path}")
        name = f"coplay_agent_{path.stem}"
        # As `python path/to/file.py` would: the file's own folder on the path, so it imports its neighbours.
        if str(path.resolve().parent) not in sys.path:
            sys.path.insert(0, str(path.resolve().parent))
        loader = importlib.util.spec_from_file_location(name, path)
        if loader is None or loader.loader is None:
            raise ConfigError(f"agent {spec!r}: {path} cannot be imported as a Python module")
        loaded = importlib.util.module_from_spec(loader)
        sys.modules[name] = loaded
        try:
            loader.loader.exec_module(loaded)
        except Exception as error:
            del sys.modules[name]
            raise ConfigError(f"agent {spec!r}: importing {path} failed: {type(error).__name__}: {error}") from error
        return loaded
    # The console script does not put the working folder on the path, as `python -m` does: look there last.
    added = str(Path.cwd()) not in sys.path and "" not in sys.path
    if added:
        sys.path.append(str(Path.cwd()))
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as error:
        if error.name is not None and module.startswith(error.name):
            raise ConfigError(
                f"agent {spec!r}: no module named {error.name!r}; give a partner spec (kinds: {_kinds()}) "
                "or module:callable, with the module importable or a path to a .py file"
            ) from None
        raise ConfigError(f"agent {spec!r}: importing {module} failed: {error}") from error
    except Exception as error:
        raise ConfigError(f"agent {spec!r}: importing {module} failed: {type(error).__name__}: {error}") from error
    finally:
        if added:
            sys.path.remove(str(Path.cwd()))


def _kinds() -> str:
    from partners.registry import KINDS

    return ", ".join(KINDS)


def _attribute(module: Any, dotted: str, spec: str) -> Any:
    found = module
    for i, part in enumerate(dotted.split(".")):
        if not part.isidentifier():
            raise ConfigError(f"agent {spec!r}: {dotted!r} is not a Python name (module:callable)")
        try:
            found = getattr(found, part)
        except AttributeError:
            where = ".".join([module.__name__, *dotted.split(".")[:i]])
            public = sorted(n for n in vars(found) if not n.startswith("_") and callable(getattr(found, n)))
            raise ConfigError(
                f"agent {spec!r}: {where} has no attribute {part!r}; its callables: {', '.join(public) or 'none'}"
            ) from None
    return found


def _accepted(candidate: Any) -> dict[str, bool]:
    """Which of ``FACTORY_KEYWORDS`` ``candidate`` takes by keyword."""
    try:
        parameters = inspect.signature(candidate).parameters.values()
    except (TypeError, ValueError):
        return dict.fromkeys(FACTORY_KEYWORDS, False)
    varkw = any(p.kind is p.VAR_KEYWORD for p in parameters)
    named = {p.name for p in parameters if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
    return {key: varkw or key in named for key in FACTORY_KEYWORDS}


def _only_variadic(candidate: Any) -> bool:
    """Whether ``candidate`` takes ``*args`` (and perhaps ``**kwargs``) and no named parameter."""
    parameters = inspect.signature(candidate).parameters.values()
    return any(p.kind is p.VAR_POSITIONAL for p in parameters) and all(
        p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD) for p in parameters
    )


def _required(candidate: Any) -> list[str] | None:
    """The names of ``candidate``'s parameters without a default; None where its signature cannot be read."""
    try:
        parameters = inspect.signature(candidate).parameters.values()
    except (TypeError, ValueError):
        return None
    return [p.name for p in parameters if p.default is p.empty and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]


def _from_object(found: Any, spec: str, seat: str, config: MazeConfig) -> Partner:
    """A partner from what ``module:callable`` named: a partner, a factory of one, or a policy to wrap."""
    if not isinstance(found, type) and not _lacks(found):
        return found
    if not callable(found):
        raise ConfigError(
            f"agent {spec!r} is a {type(found).__name__}, not callable: give a policy f(observation) -> action, "
            "a Partner, or a factory returning one"
        )
    required = _required(found)
    if required is None or (not isinstance(found, type) and _only_variadic(found)):
        # A builtin, or a callable of *args alone (a torch module's __call__): taken as a policy, its actions checked
        return PolicyPartner(found, spec)
    if isinstance(found, type) or set(required) <= set(FACTORY_KEYWORDS):
        others = [name for name in required if name not in FACTORY_KEYWORDS]
        if others:
            raise ConfigError(
                f"agent {spec!r}: the class needs {others} to be made; a factory may take only seat= and config="
            )
        given = {"seat": seat, "config": config}
        made = found(**{key: given[key] for key, takes in _accepted(found).items() if takes})
        lacking = ["an instance"] if isinstance(made, type) else _lacks(made)
        if lacking:
            raise ConfigError(
                f"agent {spec!r} returned a {type(made).__name__}, not a Partner (it lacks {lacking}); "
                "a factory must return an object with name, reset(seat, *, seed=None) and act(observation)"
            )
        return made
    if len(required) == 1:
        return PolicyPartner(found, spec)
    raise ConfigError(
        f"agent {spec!r} takes {len(required)} arguments {required}: give a policy f(observation) -> action, "
        "or a factory f(seat=, config=) returning a Partner"
    )


def load_agent(spec: str, seat: str, config: MazeConfig | None = None) -> Partner:
    """The agent of ``spec`` to play in ``seat``: a partner spec, or ``module:callable``; ConfigError if unusable.

    A spec whose part before the first ':' is a partner kind (``partners.registry.KINDS``) is built by
    ``make_partner``. Otherwise it is ``module:callable`` (the module importable, or a path to a .py file; the
    callable a dotted name in it): a Partner object is used as it is; a class, or a callable whose only
    required parameters are ``seat`` and ``config``, is a factory, called with those of ``seat=`` and
    ``config=`` it takes; a callable of one argument is a policy, observation -> action, wrapped in a
    ``PolicyPartner`` that refuses actions that are not finite or not of shape (1,).

    Args:
        spec: a partner spec (``learned:agent-tilt_x.pt``) or ``module:callable`` (``mypkg.policies:act``,
            ``policies.py:make_agent``).
        seat: the seat it will play, ``"tilt_x"`` or ``"tilt_y"``.
        config: the maze it plays (default ``MazeConfig()``), handed to a partner spec and to a factory that
            takes ``config=``.

    Returns:
        A ``Partner``: built from the partner spec, the object named, what the factory returned, or the policy
            wrapped in a ``PolicyPartner``.

    Raises:
        ConfigError: an unknown seat; a spec that is neither a partner spec nor ``module:callable``; a module or
            file that cannot be imported, or that lacks the callable; something named that is not callable, a
            factory that needs other arguments or returns no ``Partner``, or a callable of two or more required
            arguments; or a partner spec ``make_partner`` refuses.
        FileError: a file a partner spec names that cannot be used.
    """
    from partners.registry import KINDS, make_partner

    config = config or MazeConfig()
    check_seat(seat)
    spec = spec.strip()
    kind = spec.partition(":")[0].strip()
    if kind in KINDS:
        return make_partner(spec, config, seat=seat)
    module, colon, name = spec.rpartition(":")
    if not colon or not module or not name:
        raise ConfigError(
            f"unknown agent {spec!r}: give a partner spec (kinds: {', '.join(KINDS)}) "
            "or module:callable for a policy of your own"
        )
    return _from_object(_attribute(_import(module, spec), name, spec), spec, seat, config)


def describe_agent(agent: Any) -> dict[str, Any] | None:
    """The agent's ``describe()``, where it has one that works (it goes into the evaluation's file).

    Args:
        agent: any partner; a third-party one may lack ``describe`` or have one that fails.

    Returns:
        A copy of what ``describe()`` returned, or None where it has none, it raised, or it returned no dict.
    """
    hook = getattr(agent, "describe", None)
    if not callable(hook):
        return None
    try:
        described = hook()
    except Exception:  # a third-party agent's describe() must not stop its evaluation
        return None
    return dict(described) if isinstance(described, dict) else None


@dataclass(frozen=True)
class MemberResult:
    """How the agent did with one member of the suite: every trial's score and success, in trial order.

    Attributes:
        name: the member's name.
        kind: the member's kind (``Member.kind``).
        rung: the member's rung on the ladder for its seat (0: the easiest).
        description: the member's description.
        scores: each trial's score: the task's ``max_frames`` (200) minus the frames used on success, else 0.
        successes: whether each trial reached the goal.
        frames: each trial's frames played.
    """

    name: str
    kind: str
    rung: int
    description: str
    scores: tuple[int, ...]
    successes: tuple[bool, ...]
    frames: tuple[int, ...]

    @property
    def n(self) -> int:
        """The number of trials."""
        return len(self.scores)


@dataclass(frozen=True)
class Evaluation:
    """One agent in one seat against a suite on a task: who, where, and every trial with every member.

    Attributes:
        agent: the agent's spec, as given.
        seat: the agent's seat.
        task_id: the task played (``maze-paper-v1``).
        task_version: the task's version.
        task_description: the task's line about itself.
        suite: the suite's name.
        suite_version: the suite's version.
        suite_description: the suite's description.
        seed: the session seed every member's trials were played with (the suite's).
        trials: the trials played with each member.
        members: the results with each member, in the order they played (by rung).
        agent_description: what the agent's ``describe()`` said (``describe_agent``), or None.
    """

    agent: str
    seat: str
    task_id: str
    task_version: int
    task_description: str
    suite: str
    suite_version: int
    suite_description: str
    seed: int
    trials: int
    members: tuple[MemberResult, ...]
    agent_description: dict[str, Any] | None = field(default=None)


def _members(suite: Any, seat: str, only: Sequence[str] | None) -> list[Any]:
    members = list(suite.members(other_seat(seat)))
    if only is None:
        return members
    names = [m.name for m in members]
    unknown = [name for name in only if name not in names]
    if unknown:
        raise ConfigError(
            f"suite {suite.name} has no member {unknown} filling {other_seat(seat)}; its members: {', '.join(names)}"
        )
    if not only:
        raise ConfigError(f"members: name at least one of suite {suite.name}'s: {', '.join(names)}")
    return [m for m in members if m.name in only]


def evaluate(
    agent_spec: str,
    seat: str,
    *,
    suite: str = "eval-v1",
    task: str = "maze-paper-v1",
    trials: int | None = None,
    members: Sequence[str] | None = None,
    progress: bool = True,
) -> Evaluation:
    """Play ``agent_spec`` in ``seat`` with every member of ``suite`` that fills the other seat, on ``task``.

    Each member plays ``trials`` trials (default: the suite's ``default_trials``) seeded by the suite's seed,
    with a fresh agent and a fresh partner; ``members`` (names) plays only those. Everything is built and checked
    before the first trial, so a bad spec, task, suite or member fails at once with a ConfigError naming the
    choices.

    Args:
        agent_spec: the agent, as ``load_agent`` reads it: a partner spec (``learned:agent-tilt_x.pt``) or
            ``module:callable``.
        seat: the agent's seat; the members fill the other.
        suite: a shipped suite's name or a suite TOML file.
        task: the task played (``coplay.TASKS``).
        trials: trials with each member (default: the suite's).
        members: only these members, by name.
        progress: a progress bar on stderr.

    Returns:
        An ``Evaluation``: every trial's score and success with every member
            (``coplay.benchmark.evaluation_output`` summarises and writes it).

    Raises:
        ConfigError: an unknown agent kind, seat, task, suite or member.
        FileError: an agent file that cannot be used.

    Examples:
        >>> from coplay.benchmark.evaluate import evaluate
        >>> result = evaluate("scripted:expert", "tilt_x", trials=2, members=["cautious"], progress=False)
        >>> [(m.name, m.n) for m in result.members]
        [('cautious', 2)]
        >>> all(0 <= score <= 200 for score in result.members[0].scores)
        True
    """
    from tqdm import tqdm

    from coplay.benchmark.suite import load_suite
    from coplay.play import iter_trials
    from coplay.tasks import get_task

    check_seat(seat)
    the_task, the_suite = get_task(task), load_suite(suite)
    trials = the_suite.default_trials if trials is None else trials
    if not isinstance(trials, int) or trials < 1:
        raise ConfigError(f"trials must be a whole number >= 1, got {trials!r}")
    playing = _members(the_suite, seat, members)
    if not playing:
        raise ConfigError(f"suite {the_suite.name} has no member that fills {other_seat(seat)}")
    env = the_task.make_env()
    config, other = env.config, other_seat(seat)
    first = load_agent(agent_spec, seat, config)
    for member in playing:
        member.make(config, other)  # a member that cannot be built fails now, not after an hour of trials
    results = []
    bar = tqdm(total=len(playing) * trials, desc=f"evaluate {agent_spec}", unit="trial", disable=not progress)
    try:
        for i, member in enumerate(playing):
            agent = first if i == 0 else load_agent(agent_spec, seat, config)
            bar.set_postfix_str(member.name)
            played, pair = [], {seat: agent, other: member.make(config, other)}
            try:
                for result in iter_trials(env, pair, trials, seed=the_suite.seed):
                    played.append(result)
                    bar.update(1)
            except ConfigError as error:  # an agent's bad action: say where it happened
                raise ConfigError(f"{error} (with {member.name}, trial {len(played)})") from error
            results.append(
                MemberResult(
                    member.name,
                    member.kind,
                    int(member.rung),
                    member.description,
                    tuple(int(r.score) for r in played),
                    tuple(bool(r.success) for r in played),
                    tuple(int(r.frames) for r in played),
                )  # fmt: skip
            )
    finally:
        bar.close()
        env.close()
    return Evaluation(
        agent=agent_spec, seat=seat,
        task_id=the_task.id, task_version=int(the_task.version), task_description=the_task.description,
        suite=the_suite.name, suite_version=int(the_suite.version), suite_description=the_suite.description,
        seed=int(the_suite.seed), trials=trials, members=tuple(results), agent_description=describe_agent(first),
    )  # fmt: skip
