"""run_trials: any two partners, one in each seat, on any tray backend, optionally recorded."""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from coplay.core.seeding import derive_seed
from coplay.env import SEATS, MazeEnv
from coplay.play.partner import Partner, PartnerBase, SeatInfo, StepInfo, Transition, step_info

if TYPE_CHECKING:
    from coplay.play.recording import Recorder


@dataclass(frozen=True)
class TrialResult:
    """How one trial went: score as the paper counts it (200 minus frames used; 0 without the goal)."""

    trial: int
    score: int
    success: bool
    frames: int
    start_corner: int | None


@dataclass(frozen=True)
class Summary:
    """Success rate, mean score with its standard error, and mean frames over some trials."""

    trials: int
    success_rate: float
    mean_score: float
    score_sem: float
    mean_frames: float

    @classmethod
    def of(cls, results: Sequence[TrialResult]) -> Summary:
        if not results:
            return cls(0, math.nan, math.nan, math.nan, math.nan)
        scores = [r.score for r in results]
        sem = statistics.stdev(scores) / math.sqrt(len(scores)) if len(scores) > 1 else math.nan
        return cls(
            len(results),
            sum(r.success for r in results) / len(results),
            statistics.fmean(scores),
            sem,
            statistics.fmean(r.frames for r in results),
        )


# The rules of a trial, stated once: iter_trials and the worlds of coplay.play.world_trials both play by them.


def trial_corner(trial: int, n_starts: int) -> int:
    """The start corner of trial ``trial`` of a seeded run: ``trial`` mod ``n_starts`` (the config's starts)."""
    return trial % n_starts


def trial_reset(seed: int | None, trial: int, n_starts: int) -> tuple[int | None, dict[str, Any] | None]:
    """``MazeEnv.reset``'s ``seed`` and ``options`` for trial ``trial`` of a run seeded with ``seed``.

    Unseeded, neither: the env's own turn of starts. Seeded, trial t starts in corner ``trial_corner(t)``:
    trial 0 by the seed itself (a seeded reset seeds the env's noise and starts in corner 0), every other
    trial by naming its corner, so a run played in pieces is the run played at once.
    """
    if seed is None:
        return None, None
    if trial == 0:
        return seed, None
    return None, {"start_corner": trial_corner(trial, n_starts)}


def partner_seed(seed: int | None, trial: int, seat: str) -> int | None:
    """A distinct, reproducible seed for each partner in each trial."""
    if seed is None:
        return None
    return derive_seed(seed, trial, SEATS.index(seat))


def reset_partners(partners: Mapping[str, Partner], seed: int | None, trial: int) -> None:
    """Reset each partner for its seat in trial ``trial`` of a run seeded with ``seed`` (after the env's reset)."""
    for seat, partner in partners.items():
        partner.reset(seat, seed=partner_seed(seed, trial, seat))


def trial_result(trial: int, info: Mapping[str, Any], world: int | None = None) -> TrialResult:
    """Trial ``trial``'s result from a seat's info at its end: a ``SeatInfo``, or a batched one and the ``world``."""

    def value(key: str) -> Any:
        return info[key] if world is None else info[key][world]

    corner = value("start_corner")
    return TrialResult(
        trial, int(value("score")), bool(value("success")), int(value("frame")), None if corner is None else int(corner)
    )


def learns(partner: object) -> bool:
    """Whether ``partner`` learns from its transitions: it has an ``observe`` other than the protocol's no-op."""
    return getattr(type(partner), "observe", None) not in (PartnerBase.observe, Partner.observe, None)


def run_trials(env: MazeEnv, partners: Mapping[str, Partner], n_trials: int, **options: Any) -> list[TrialResult]:
    """Play ``n_trials`` trials with ``partners[seat]`` in each seat and return their results; see ``iter_trials``."""
    return list(iter_trials(env, partners, n_trials, **options))


def check_partners(partners: Mapping[str, Partner]) -> None:
    """Refuse ``partners`` unless they fill each seat once, each with its own ``Partner`` (ValueError, TypeError)."""
    missing = [seat for seat in SEATS if seat not in partners]
    unknown = [seat for seat in partners if seat not in SEATS]
    if missing or unknown:
        raise ValueError(f"partners must fill exactly the seats {list(SEATS)}; missing {missing}, unknown {unknown}")
    for seat, partner in partners.items():
        lacking = [n for n in ("name", "reset", "act") if not hasattr(partner, n)]
        if lacking:
            raise TypeError(f"the partner for {seat} is not a partners.Partner: it lacks {lacking}")
    if partners["tilt_x"] is partners["tilt_y"]:
        raise ValueError("one partner object cannot fill both seats (its reset for one seat would undo the other)")


def iter_trials(
    env: MazeEnv,
    partners: Mapping[str, Partner],
    n_trials: int,
    *,
    recorder: Recorder | None = None,
    seed: int | None = None,
    on_step: Callable[[MazeEnv, int], None] | None = None,
    first_trial: int = 0,
    on_trial_start: Callable[[int], None] | None = None,
    step: int | None = None,
) -> Iterator[TrialResult]:
    """Play trials with ``partners[seat]`` in each seat, yielding each result as it ends.

    Every partner is reset at each trial's start and ``observe``s each of its
    transitions. With a ``recorder`` every frame is recorded; a trial cut short
    by an exception (a partner's bad action, Ctrl-C) is still written, marked
    incomplete, before the exception goes on. ``on_step(env, trial)`` is called
    after each reset and step (to render, for instance); ``on_trial_start(trial)``
    once the tray is reset, before the first frame (a lab session's cue). With
    a ``seed`` the whole run is reproducible; ``step`` goes into the recording,
    to tell apart protocol steps that replay the same seeds.

    Trials are numbered from ``first_trial``: with a seed, trial t starts in
    corner t mod 3 and its partners get the seeds of trial t, so a run played
    in pieces (``first_trial`` 0, then 5, ...) is the run played at once.
    """
    check_partners(partners)
    if n_trials < 0 or first_trial < 0:
        raise ValueError(f"n_trials and first_trial must be >= 0, got {n_trials} and {first_trial}")
    # Partners that do not learn keep the no-op observe: skip building their transitions.
    learners = {seat: p for seat, p in partners.items() if learns(p)}
    n_starts = len(env.config.starts)
    for trial in range(first_trial, first_trial + n_trials):
        reset_seed, options = trial_reset(seed, trial, n_starts)
        obs, infos = env.reset(seed=reset_seed, options=options)
        reset_partners(partners, seed, trial)
        if on_trial_start is not None:
            on_trial_start(trial)
        if recorder is not None:
            recorder.begin_trial(seed=seed, run_trial=trial, start_corner=infos["tilt_x"]["start_corner"], step=step)
        try:
            if on_step:
                on_step(env, trial)
            while env.agents:
                obs, infos = _frame(env, partners, learners, obs, recorder)
                if on_step:
                    on_step(env, trial)
        except BaseException as error:
            env.halt()  # a real tray stops before anything else is done about the error
            if recorder is not None:
                info = infos["tilt_x"]
                recorder.end_trial(info, complete=False, error=f"{type(error).__name__}: {error}")
            raise
        info = infos["tilt_x"]
        if recorder is not None:
            recorder.end_trial(info)
        yield trial_result(trial, info)


def _frame(
    env: MazeEnv,
    partners: Mapping[str, Partner],
    learners: Mapping[str, Partner],
    obs: dict,
    recorder: Recorder | None,
) -> tuple[dict, dict]:
    """One control frame: both partners act, the env steps, the recorder writes it down, learners observe."""
    actions = {seat: partners[seat].act(obs[seat]) for seat in SEATS}
    steps = {seat: step_info(partners[seat]) for seat in SEATS}
    next_obs, rewards, terminations, truncations, infos = env.step(actions)
    if recorder is not None:
        # Recorded before anyone observes it: the frame happened, whatever a learner then does.
        info = infos["tilt_x"]
        recorder.record_frame(
            frame=info["frame"] - 1,
            observation=obs["tilt_x"],
            actions=actions,
            intents={"tilt_x": steps["tilt_x"].get("intent"), "tilt_y": steps["tilt_y"].get("intent")},
            applied_rates={"tilt_x": info["applied_rate_tilt_x"], "tilt_y": info["applied_rate_tilt_y"]},
            reward=rewards["tilt_x"],
            terminated=terminations["tilt_x"],
            truncated=truncations["tilt_x"],
            truncation_reason=env.truncation_reason,
            next_observation=next_obs["tilt_x"],
            timing=info.get("timing"),
            inputs={seat: steps[seat]["input"] for seat in SEATS if "input" in steps[seat]},
        )
    for seat, partner in learners.items():
        partner.observe(
            transition(seat, obs, actions, rewards, next_obs, terminations, truncations, infos, steps[seat])
        )
    return next_obs, infos


def transition(
    seat: str,
    obs: Mapping[str, np.ndarray],
    actions: Mapping[str, np.ndarray],
    rewards: Mapping[str, float],
    next_obs: Mapping[str, np.ndarray],
    terminations: Mapping[str, bool],
    truncations: Mapping[str, bool],
    infos: Mapping[str, SeatInfo],
    partner_info: StepInfo | None = None,
) -> Transition:
    """What a partner's ``observe`` gets: one seat's share of a step of the parallel env."""
    return {
        "seat": seat,
        "observation": obs[seat],
        "action": actions[seat],
        "reward": rewards[seat],
        "next_observation": next_obs[seat],
        "terminated": terminations[seat],
        "truncated": truncations[seat],
        "info": infos[seat],
        "partner_info": partner_info or {},
    }
