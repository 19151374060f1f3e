"""ProtocolRun: a protocol played out, learners in one or both seats, checkpointed after every step.

Every trial goes through ``coplay.play.iter_trials``, the loop that also runs
lab sessions, so a learner meets a scripted persona here exactly as it would
meet a person. After each step the whole run (learners, buffers, optimisers,
protocol position, trial history, torch's RNG) is written atomically to
``run.pt``, each learner to ``agent-<seat>.pt`` (a ``learned:FILE``), and
the trial table to ``trials.csv``, by the run's ``trainers.run_folder.RunFolder``;
``ProtocolRun.resume`` continues from ``run.pt`` and gives what the
uninterrupted run would have given. What a run calls as it plays (a rest
between blocks, the start and end of a trial, a recorder, loggers) is one
``RunHooks``.

``run_lockstep`` plays several runs side by side with every learner's updates
in one ``trainers.population.PopulationLearner``: each run learns what it
would have learned alone, to float rounding (which the trials that follow
an update may amplify: a run beside others is not the run alone to the bit).
"""

from __future__ import annotations

import functools
import sys
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from coplay.core.seeding import derive_seed
from coplay.env import SEATS, MazeEnv
from coplay.play import Summary, TrialResult, iter_trials
from coplay.play.recording import Recorder
from partners.base import Partner
from trainers.checkpoint import CheckpointError
from trainers.diagnostics import CollapseWatch, bounds_for, probe
from trainers.protocol import Protocol, Step
from trainers.run_folder import RunFolder, RunState
from trainers.sac import SACTrainer

OFFLINE_CHUNK = 1000  # offline updates between progress refreshes


@dataclass(frozen=True)
class RunHooks:
    """What a ``ProtocolRun`` calls as it plays, and where it reports; each is optional.

    Args:
        on_rest: called with the step's index after a step with ``rest = true`` (not after the last step).
        on_trial_start: called with the trial's number after the tray is reset, before the trial's first frame.
        on_trial_end: called with each trial's history row after it (a training trial's after its checkpoint).
        recorder: makes the recorder of every trial (``coplay.play.recording.Recorder``) from the run's seats,
            once, when the run starts playing: a resumed run's seats are those ``ProtocolRun.resume`` rebuilt. A
            resumed run lets it record again the trials its checkpoint had not seen.
        loggers: TorchRL loggers (``log_scalar``): the training scores, the tests and the learner's probes.

    Examples:
        >>> hooks = RunHooks(on_rest=lambda step: print(f"rest after step {step}"))
        >>> hooks.on_rest(1)
        rest after step 1
    """

    on_rest: Callable[[int], None] | None = None
    on_trial_start: Callable[[int], None] | None = None
    on_trial_end: Callable[[dict[str, Any]], None] | None = None
    recorder: Callable[[Mapping[str, Partner]], Recorder] | None = None
    loggers: Sequence[Any] = ()


class ProtocolRun:
    """Plays ``protocol`` with ``seats`` (a ``SACTrainer`` or any partner in each seat) on ``env``.

    ``partner_specs`` names how each non-learning seat was made (as
    ``partners.make_partner`` takes it), which ``resume`` needs to rebuild it.
    ``out`` receives checkpoints and the learning curve
    (``trainers.run_folder.RunFolder``); without it nothing is written.

    ``trainers.launch.new_run`` builds one from specs, as ``coplay train`` does.

    Args:
        protocol: the protocol (``trainers.load_protocol``).
        seats: each seat's player; a ``SACTrainer`` in a seat learns there.
        env: the env the trials are played on.
        seed: the run's seed (its trials' seeds and the networks' initial weights).
        out: the run's folder: a path for a new run (refused if it holds one), a ``RunFolder`` to write as it is
            (``resume`` gives the one it read), or None.
        partner_specs: each non-learning seat's spec, for ``resume``.
        progress: a progress bar on stderr.
        bar_position: the line of its progress bar, where several runs show theirs at once.
        hooks: what the run calls as it plays (``RunHooks``).
        checkpoint_every_trial: checkpoint after every trial, not only after every step.
        diagnose: keep the learner's diagnostics (``learner.csv``).

    Raises:
        OutputExistsError: ``out`` is a path that holds a run already (continue it with ``ProtocolRun.resume``).

    Examples:
        >>> import coplay
        >>> from partners import make_partner
        >>> from trainers import ProtocolRun, SACConfig, SACTrainer
        >>> from trainers.protocol import parse_protocol
        >>> protocol = parse_protocol({"name": "tiny", "steps": [{"kind": "train", "trials": 1,
        ...                            "updates_per_trial": 2}, {"kind": "test", "trials": 1}]})
        >>> env = coplay.parallel_env(config=coplay.MazeConfig(max_frames=10))
        >>> seats = {"tilt_x": SACTrainer(SACConfig(), seat="tilt_x", maze=env.config),
        ...          "tilt_y": make_partner("scripted:expert", env.config, seat="tilt_y")}
        >>> history = ProtocolRun(protocol, seats, env=env, seed=0, progress=False).run()
        >>> [row["kind"] for row in history]
        ['train', 'test']
    """

    def __init__(
        self,
        protocol: Protocol,
        seats: Mapping[str, Partner],
        *,
        env: MazeEnv,
        seed: int = 0,
        out: str | Path | RunFolder | None = None,
        partner_specs: Mapping[str, str | None] | None = None,
        progress: bool = True,
        bar_position: int | None = None,
        hooks: RunHooks | None = None,
        checkpoint_every_trial: bool = False,
        diagnose: bool = True,
    ) -> None:
        self.protocol, self.env, self.seed = protocol, env, int(seed)
        self.seats = dict(seats)
        self.learners = {seat: p for seat, p in self.seats.items() if isinstance(p, SACTrainer)}
        if not self.learners:
            raise ValueError("a protocol needs a learner (a trainers.SACTrainer) in at least one seat")
        if any(step.agent for step in protocol.steps) and len(self.learners) != 1:
            raise ValueError(
                f"protocol {protocol.name!r} puts another player in the agent's seat: it needs one learner"
            )
        for learner in self.learners.values():
            learner.set_buffer_size(protocol.buffer_size)
        self.folder = out if isinstance(out, RunFolder) or out is None else RunFolder.new(out)
        self.partner_specs = dict(partner_specs or {})
        self.progress, self.bar_position, self.hooks = progress, bar_position, hooks or RunHooks()
        self.position = 0  # steps of the schedule completed
        self.trials_played = 0  # training trials so far: each one's number picks its seeds
        self.step_trials = self.step_frames = 0  # of the step in progress, for a checkpoint inside it
        self.recorder: Recorder | None = None  # made by hooks.recorder when the run starts playing
        self._resumed = False  # restored from a checkpoint: the trials it had not seen are played again
        self.checkpoint_every_trial = checkpoint_every_trial
        self.history: list[dict[str, Any]] = []
        # trainers.diagnostics: each learner probed after every training trial and offline chunk (learner.csv),
        # and a run that shows the signature of collapse says so (run.json's "warnings").
        self.diagnose = diagnose
        self.diagnostics: list[dict[str, Any]] = []
        self.watches = {seat: CollapseWatch() for seat in self.learners}
        self._bar: Any = None
        # run_lockstep's rendezvous: called wherever the learners may have updates queued (SACTrainer.deferred).
        self.sync: Callable[[], None] | None = None

    def in_lockstep(self, sync: Callable[[], None] | None) -> None:
        """Queue the learners' updates for ``sync`` (``run_lockstep``'s meeting) to run, or with None run them
        here again."""
        self.sync = sync
        for trainer in self.learners.values():
            trainer.deferred = sync is not None

    # -- running --------------------------------------------------------------------------------
    def run(self) -> list[dict[str, Any]]:
        """Play the remaining steps; the history of every trial (one dict per trial)."""
        schedule = self.protocol.schedule()
        self._open_recorder()
        if self.position == 0 and not self.history:
            torch.manual_seed(self.seed)
        if self.position >= len(schedule):
            # Resumed from a run.pt of its last step whose run.json was never written (a worker killed in
            # between): write it now, so the run counts as finished.
            self.checkpoint()
        self._open_bar(len(schedule))
        try:
            for index in range(self.position, len(schedule)):
                step = schedule[index]
                self._bar_text(f"step {index + 1}/{len(schedule)}: {step.kind}")
                getattr(self, f"_{step.kind}")(step, index)
                self.position = index + 1
                self.step_trials = self.step_frames = 0
                self.checkpoint()
                if self._bar is not None:
                    self._bar.update(1)
                if step.rest and self.hooks.on_rest is not None and index + 1 < len(schedule):
                    self.hooks.on_rest(index)
        finally:
            if self._bar is not None:
                self._bar.close()
        if self.folder is not None:
            self.folder.write_figures(self.history, self.diagnostics, title=self._title())
        return self.history

    def _open_recorder(self) -> None:
        """The recorder ``hooks.recorder`` makes, once; told what a resumed run plays again."""
        if self.recorder is not None or self.hooks.recorder is None:
            return
        self.recorder = self.hooks.recorder(dict(self.seats))
        if self._resumed:  # what the checkpoint had not seen is played again; what was recorded of it stays
            done, trials, seed = self.position, self.trials_played, self.seed
            self.recorder.allow_replay(lambda s, trial, step: step is not None and step >= done and
                                       not (s == seed and trial < trials))  # fmt: skip

    def _train(self, step: Step, index: int) -> None:
        for learner in self.learners.values():
            learner.training = True
            learner.updates_per_frame, learner.updates_per_trial = step.updates_per_frame, step.updates_per_trial
        frames = self.step_frames  # a run resumed inside this step has played some of it
        if step.frames and frames >= step.frames:
            return
        trials = iter_trials(
            self.env, self.seats, step.trials - self.step_trials if step.trials else 10**9, seed=self.seed,
            first_trial=self.trials_played, recorder=self.recorder, on_trial_start=self.hooks.on_trial_start,
            step=index,
        )  # fmt: skip
        for result in trials:
            if self.sync is not None:
                self.sync()  # the trial's updates, before its row records the learner's update count
            self.trials_played += 1
            frames += result.frames
            self.step_trials, self.step_frames = self.step_trials + 1, frames
            row = self._add("train", index, result)
            self._probe("train", index)
            if self.checkpoint_every_trial:
                self.checkpoint()  # first: a lab session that crashes from here on resumes at the next trial
            if self.hooks.on_trial_end is not None:
                self.hooks.on_trial_end(row)
            if step.frames and frames >= step.frames:
                break

    def _offline(self, step: Step, index: int) -> None:
        done = 0
        # An offline step runs whole between checkpoints, so a resumed run starts it again from the top too.
        for learner in self.learners.values():
            if learner.config.reset_offline:
                learner.reset_networks()
        while done < step.updates:
            n = min(OFFLINE_CHUNK, step.updates - done)
            for learner in self.learners.values():
                learner.update(n)
            if self.sync is not None:
                self.sync()
            done += n
            self._probe("offline", index)
            self._bar_text(f"step {index + 1}: offline {done}/{step.updates} updates")

    def _test(self, step: Step, index: int) -> None:
        seats = dict(self.seats)
        if step.agent is not None:
            (seat,) = self.learners
            seats[seat] = self._partner(step.agent, seat)
        for learner in self.learners.values():
            learner.training = False
        try:
            # The same seeds for every test: each point of the learning curve meets the same starts and partners.
            trials = iter_trials(
                self.env, seats, step.trials, seed=derive_seed(self.seed, 1), recorder=self.recorder,
                on_trial_start=self.hooks.on_trial_start, step=index,
            )  # fmt: skip
            results, rows = [], []
            for result in trials:  # each test trial ends as a training trial does: a live session's person hears it
                results.append(result)
                rows.append(self._add("test", index, result, agent=step.agent))
                if self.hooks.on_trial_end is not None:
                    self.hooks.on_trial_end(rows[-1])
        finally:
            for learner in self.learners.values():
                learner.training = True
        summary = Summary.of(results)
        frames = rows[-1]["agent_frames"] if rows else 0
        tag = "test_expert" if step.agent else "test"
        for name, value in (("success_rate", summary.success_rate), ("mean_score", summary.mean_score)):
            self._log(f"{tag}/{name}", value, frames)
        if step.agent is None:
            for seat, learner in self.learners.items():
                self._warn(self.watches[seat].on_test(summary.success_rate, learner.learner.updates), seat)
        self._bar_text(f"test: {summary.success_rate:.0%} success, score {summary.mean_score:.1f}")

    def _partner(self, spec: str, seat: str) -> Partner:
        from partners.registry import make_partner

        return make_partner(spec, self.env.config, seat=seat)

    def _add(self, kind: str, index: int, result: TrialResult, agent: str | None = None) -> dict[str, Any]:
        learner = next(iter(self.learners.values()))
        row: dict[str, Any] = {
            "kind": kind,
            "step": index,
            "trial": self.trials_played - 1 if kind == "train" else result.trial,
            "score": result.score,
            "success": result.success,
            "frames": result.frames,
            "start_corner": result.start_corner,
            "agent_frames": learner.frames_seen,
            "agent_updates": learner.learner.updates,
            "agent": agent or "learner",
        }
        self.history.append(row)
        if kind == "train":
            self._log("train/score", result.score, row["trial"])
            recent = [r["success"] for r in self.history if r["kind"] == "train"][-10:]
            self._bar_text(f"trial {row['trial'] + 1}: score {result.score}, success (last 10) {np.mean(recent):.0%}")
        return row

    def _probe(self, kind: str, index: int) -> None:
        """Probe every learner (``trainers.diagnostics.probe``): a row of learner.csv, ``learner/*`` scalars."""
        if not self.diagnose:
            return
        cfg = self.env.config
        for seat, trainer in self.learners.items():
            learner = trainer.learner
            numbers = probe(learner, bounds_for(learner, step_reward=cfg.step_reward, goal_reward=cfg.goal_reward))
            if not numbers:
                continue
            self.diagnostics.append({"seat": seat, "kind": kind, "step": index, "trial": self.trials_played,
                                     "frames": trainer.frames_seen, "updates": learner.updates, **numbers})  # fmt: skip
            prefix = "learner" if len(self.learners) == 1 else f"learner/{seat}"
            for name, value in numbers.items():
                self._log(f"{prefix}/{name}", value, learner.updates)
            phase = index if kind == "offline" else None
            self._warn(self.watches[seat].on_probe(numbers, learner.updates, phase), seat)

    def _warn(self, said: list[str], seat: str) -> None:
        for text in said:
            line = f"coplay train: {self.protocol.name} seed {self.seed} ({seat}): warning: {text}"
            if self._bar is not None:
                self._bar.write(line, file=sys.stderr)
            else:
                print(line, file=sys.stderr, flush=True)

    # -- output ---------------------------------------------------------------------------------
    def _log(self, name: str, value: float, step: int) -> None:
        for logger in self.hooks.loggers:
            logger.log_scalar(name, float(value), step=step)

    def _open_bar(self, total: int) -> None:
        if self.progress:
            from tqdm import tqdm

            desc = self.protocol.name if self.bar_position is None else f"{self.protocol.name} s{self.seed}"
            self._bar = tqdm(total=total, initial=self.position, desc=desc, unit="step", position=self.bar_position)

    def _bar_text(self, text: str) -> None:
        if self._bar is not None:
            self._bar.set_postfix_str(text, refresh=True)

    def _title(self) -> str:
        others = {s: self.partner_specs.get(s, getattr(p, "name", "?")) for s, p in self.seats.items()}
        seats = ", ".join(f"{s}: {'learner' if s in self.learners else others[s]}" for s in SEATS)
        return f"{self.protocol.name} ({seats}; seed {self.seed})"

    def checkpoint(self) -> None:
        """Write the run into its folder (``RunFolder.write``): run.pt, each agent-<seat>.pt, trials.csv, run.json."""
        if self.folder is None:
            return
        learnt = {s: got for s, p in self.seats.items() if s not in self.learners and (got := _learnt_state(p))}
        state = RunState(
            protocol=self.protocol,
            seed=self.seed,
            maze=self.env.config,
            learners=self.learners,
            partners={s: self.partner_specs.get(s) for s in SEATS if s not in self.learners},
            torch_rng=torch.get_rng_state(),
            partner_states=learnt,
            position=self.position,
            trials_played=self.trials_played,
            step_trials=self.step_trials,
            step_frames=self.step_frames,
            history=self.history,
            diagnostics=self.diagnostics,
            watches={seat: watch.state() for seat, watch in self.watches.items()},
        )
        names = {seat: getattr(self.seats[seat], "name", seat) for seat in learnt}
        self.folder.write(state, names=names)

    def _restore(self, state: RunState) -> None:
        """Take up where ``state`` left off: the position in the protocol, the history, the watches, torch's RNG."""
        self.position, self.trials_played = state.position, state.trials_played
        self.step_trials, self.step_frames = state.step_trials, state.step_frames
        self.history, self.diagnostics = state.history, state.diagnostics
        for seat, saved in state.watches.items():
            if seat in self.watches:
                self.watches[seat].load(saved)
        self._resumed = True
        torch.set_rng_state(state.torch_rng)

    # -- resuming -------------------------------------------------------------------------------
    @classmethod
    def resume(
        cls,
        out: str | Path,
        *,
        env: MazeEnv | None = None,
        seats: Mapping[str, Partner] | None = None,
        progress: bool = True,
        hooks: RunHooks | None = None,
        checkpoint_every_trial: bool = False,
        diagnose: bool = True,
    ) -> ProtocolRun:
        """The run saved in ``out/run.pt``, ready to ``run()`` its remaining steps.

        Args:
            out: the run's folder.
            env: the env to play on (a lab session's real tray), whose config must be the run's; default: a
                ``MazeEnv`` of the run's config.
            seats: players for seats whose partner was not made from a spec (a live person).
            progress: a progress bar on stderr.
            hooks: what the run calls as it plays (``RunHooks``).
            checkpoint_every_trial: checkpoint after every trial, not only after every step.
            diagnose: keep the learner's diagnostics (``learner.csv``).

        Returns:
            The run, at the step (and trial) of its last checkpoint.

        Raises:
            CheckpointError: ``out/run.pt`` cannot be resumed (``RunFolder.read``), was played on another maze
                config than ``env``'s, or names a partner that cannot be rebuilt.
        """
        folder = RunFolder(out)
        path = folder.run_file
        state = folder.read()
        if env is not None and env.config != state.maze:
            raise CheckpointError(f"{path}: the run was played on another maze config than the env given to resume it")
        env = env or MazeEnv(state.maze)
        given = dict(seats or {})
        players: dict[str, Partner] = dict(state.learners)
        from partners.registry import make_partner

        for seat, spec in state.partners.items():
            if seat in given:
                players[seat] = given[seat]
            elif spec is None:
                raise CheckpointError(f"{path}: the {seat} partner was not made from a spec, so it cannot be rebuilt")
            else:
                players[seat] = make_partner(spec, env.config, seat=seat)
        for seat, learnt in state.partner_states.items():
            restore = getattr(players.get(seat), "load_learnt_state", None)
            if not callable(restore):
                raise CheckpointError(f"{path}: the {seat} partner learnt in the run, but the one rebuilt cannot learn")
            restore(learnt)
        run = cls(
            state.protocol, players, env=env, seed=state.seed, out=folder, partner_specs=state.partners,
            progress=progress, hooks=hooks, checkpoint_every_trial=checkpoint_every_trial, diagnose=diagnose,
        )  # fmt: skip
        run._restore(state)
        return run


def _learnt_state(partner: Partner) -> dict[str, Any] | None:
    """What ``partner`` has learnt (``learnt_state()``), if it is a partner that learns, as an adaptive persona."""
    learnt = getattr(partner, "learnt_state", None)
    return learnt() if callable(learnt) else None


# -- several runs, one population ---------------------------------------------------------------------
class _Lockstep:
    """Where the runs of ``run_lockstep`` meet: when every unfinished run waits, the population learns."""

    def __init__(self, runs: Sequence[ProtocolRun]) -> None:
        from trainers.population import PopulationLearner

        self.members = [(r, learner) for r, run in enumerate(runs) for learner in run.learners.values()]
        self.population = PopulationLearner.from_learners([learner.learner for _, learner in self.members])
        self.alive = set(range(len(runs)))
        self.waiting: set[int] = set()
        self.generation = 0
        self.failed: BaseException | None = None
        self.condition = threading.Condition()

    def sync(self, run: int) -> None:
        with self.condition:
            self.waiting.add(run)
            generation = self.generation
            if self.waiting >= self.alive and self.failed is None:
                self._learn()
            while self.generation == generation and self.failed is None:
                self.condition.wait()
            if self.failed is not None:
                raise RuntimeError("another run of the population failed") from self.failed

    def finish(self, run: int, error: BaseException | None = None) -> None:
        with self.condition:
            self.alive.discard(run)
            if error is not None and self.failed is None:
                self.failed = error
                self.condition.notify_all()
            elif self.waiting and self.waiting >= self.alive and self.failed is None:
                self._learn()

    def stop(self, error: BaseException) -> None:
        """Stop every run at its next meeting (an interrupt of the whole population)."""
        with self.condition:
            if self.failed is None:
                self.failed = error
            self.condition.notify_all()

    def _learn(self) -> None:
        # Every unfinished run waits here, so nothing else draws from the members' generators or acts.
        try:
            population = self.population
            queued = [trainer.take_deferred() for _, trainer in self.members]
            for m, taken in enumerate(queued):
                for batch in taken.batches:
                    population.add(m, batch)
            for m, taken in enumerate(queued):
                if taken.reset:
                    population.reset(m)
            counts = [taken.updates for taken in queued]
            losses = population.update(counts)
            for m, (_, trainer) in enumerate(self.members):
                if counts[m]:
                    # The trainer's learner was given the same transitions: only weights, Adam and counts move.
                    population.write_member(m, trainer.learner, buffer=False)
                    trainer.deferred_done(losses[m])
        except BaseException as error:
            self.failed = error
            raise
        finally:
            self.waiting.clear()
            self.generation += 1
            self.condition.notify_all()


def run_lockstep(runs: Sequence[ProtocolRun]) -> list[list[dict[str, Any]]]:
    """Play ``runs`` side by side, every learner's updates run together in one ``PopulationLearner``.

    Each run plays in a thread of its own up to the point where its learners
    have updates queued (the end of a training trial, a chunk of offline
    updates), then waits; when every unfinished run waits, the population
    runs all the queued updates (members with fewer wait out the rest) and
    writes each member back into its run's ``SACTrainer``. A learner only
    changes between its trials and draws only from its own generator, so
    each run learns from its trials what it would have learned alone, to
    float rounding; a policy that differs by rounding may play a later
    trial a little differently (the physics amplifies small differences),
    so runs are equal to the bit only to runs beside other members (a run
    does not depend on the others). Each run's ``run.pt`` and
    ``agent-SEAT.pt`` are ordinary: ``coplay train --resume`` continues one
    alone. The learners must share one SAC configuration. The histories, in
    the order of ``runs``.
    """
    runs = list(runs)
    if not runs:
        raise ValueError("run_lockstep needs at least one run")
    lockstep = _Lockstep(runs)
    for r, run in enumerate(runs):
        run.in_lockstep(functools.partial(lockstep.sync, r))
    histories: list[list[dict[str, Any]]] = [[] for _ in runs]
    errors: list[BaseException] = []

    def play(r: int) -> None:
        try:
            histories[r] = runs[r].run()
        except BaseException as error:
            errors.append(error)
            lockstep.finish(r, error)
        else:
            try:
                lockstep.finish(r)  # may run the others' last updates
            except BaseException as error:
                errors.append(error)

    threads = [threading.Thread(target=play, args=(r,), name=f"coplay-population-{r}") for r in range(len(runs))]
    try:
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    except BaseException as interrupt:  # Ctrl-C: each run stops at its next meeting, its last checkpoint kept
        lockstep.stop(interrupt)
        for thread in threads:
            thread.join()
        raise
    finally:
        for run in runs:
            run.in_lockstep(None)
    if errors:
        first = next((e for e in errors if not isinstance(e, RuntimeError) or e.__cause__ is None), errors[0])
        raise first
    return histories
