"""``LiveSession``: people in seats, in real time. The loop a lab session and a browser session share.

A live session is a tray backend that keeps real time (the lab's robot, or ``coplay serve``'s paced simulation),
a person in one seat (or both), and in the other seat either

- an agent learning by a protocol (``protocol``, from ``agent`` or untrained): blocks, rests, the agent and its
  buffer checkpointed after every trial (``trainers.runner.ProtocolRun``), or
- a fixed partner (``partner``, any ``partners.make_partner`` spec) for ``trials`` trials;

or, with people in both seats, ``trials`` trials of the two of them. Every frame is recorded durably (fsync'd) into
``record`` (``out/recording`` by default). ``run(resume=True)`` continues a session that was killed at its next
trial: nothing completed is lost, and a trial cut short is played again (and stays recorded as cut short).

What a session plays is its ``LivePlan``, kept in ``out/live.json`` so that a resume plays the same session.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from coplay.core.errors import ConfigError, FileError, OutputExistsError
from coplay.core.files import write_atomic
from coplay.env import SEATS, MazeEnv
from coplay.play.partner import Partner

PLAN_FILE = "live.json"
PLAN_FORMAT = "coplay-live-session"
PLAN_VERSION = 1


@dataclass(frozen=True)
class LivePlan:
    """What a live session plays. ``humans`` maps each person's seat to the spec the run records for them."""

    participant: str
    humans: dict[str, str]
    protocol: str | None = None
    agent: str | None = None  # the file of the agent to start from (a protocol that starts from a checkpoint)
    partner: str | None = None  # without a protocol: the other seat's partner
    trials: int = 10  # without a protocol
    seed: int = 0
    compile: bool = False
    notes: str = ""
    extra: dict[str, Any] = field(default_factory=dict)  # what the application keeps with it (a browser session's id)

    def __post_init__(self) -> None:
        unknown = [seat for seat in self.humans if seat not in SEATS]
        if not self.humans or unknown:
            raise ConfigError(f"a live session needs a person in one or both seats {list(SEATS)}, got {self.humans}")
        if len(self.humans) == 2 and (self.protocol or self.partner):
            raise ConfigError("with people in both seats there is no seat left for a partner or a protocol's agent")
        if len(self.humans) == 1 and bool(self.protocol) == bool(self.partner):
            raise ConfigError("give the other seat either a protocol (a learning agent) or a partner, not both")
        if self.protocol is None and not 1 <= self.trials <= 100_000:
            raise ConfigError(f"trials must be in [1, 100000], got {self.trials}")

    @property
    def other_seat(self) -> str | None:
        """The seat that is not a person's (None when people fill both)."""
        rest = [seat for seat in SEATS if seat not in self.humans]
        return rest[0] if rest else None

    def save(self, out: Path) -> None:
        data = {"format": PLAN_FORMAT, "version": PLAN_VERSION, "plan": asdict(self)}
        write_atomic(out / PLAN_FILE, json.dumps(data, indent=1))

    @classmethod
    def load(cls, out: Path) -> LivePlan:
        path = out / PLAN_FILE
        try:
            data = json.loads(path.read_text())
            if data.get("format") != PLAN_FORMAT or data.get("version") != PLAN_VERSION:
                raise ValueError(f"not a version-{PLAN_VERSION} {PLAN_FORMAT} file")
            return cls(**data["plan"])
        except FileNotFoundError:
            raise FileError(f"{path}: no live session to resume there") from None
        except (ValueError, TypeError, KeyError, AttributeError) as error:
            raise FileError(f"{path}: not a live session's plan ({error})") from None


class LiveSession:
    """``plan`` played on ``env`` with ``humans`` (seat -> the person's ``Partner``) in the folder ``out``.

    The hooks: ``on_trial_start(trial)`` after the tray is reset and before the first frame (a cue, waiting for
    the person), ``on_trial_end(row)`` with the trial's history row, ``on_rest(step)`` between a protocol's blocks.
    """

    def __init__(
        self,
        plan: LivePlan,
        env: MazeEnv,
        humans: Mapping[str, Partner],
        out: str | Path,
        *,
        record: str | Path | None = None,
        progress: bool = False,
        on_rest: Callable[[int], None] | None = None,
        on_trial_start: Callable[[int], None] | None = None,
        on_trial_end: Callable[[dict[str, Any]], None] | None = None,
    ) -> None:
        if set(humans) != set(plan.humans):
            raise ConfigError(f"the plan has people in {sorted(plan.humans)}, but partners for {sorted(humans)}")
        self.plan, self.env, self.humans, self.out = plan, env, dict(humans), Path(out)
        self.record = Path(record) if record is not None else self.out / "recording"
        self.progress, self.on_rest = progress, on_rest
        self.on_trial_start, self.on_trial_end = on_trial_start, on_trial_end
        self.history: list[dict[str, Any]] = []
        self.seats: dict[str, Partner] = {}

    def run(self, *, resume: bool = False) -> list[dict[str, Any]]:
        """Play the session (or what is left of it); its trial history."""
        started = (self.out / PLAN_FILE).exists()
        if self.plan.protocol:  # a lab session from before live.json has only the protocol run's checkpoint
            from trainers.run_folder import RunFolder

            started = started or RunFolder(self.out).holds_run
        if resume and not started:
            raise FileError(f"{self.out}: no session to resume there")
        if not resume and started:
            raise OutputExistsError(f"{self.out} holds a session: continue it with --resume, or choose another --out")
        self.out.mkdir(parents=True, exist_ok=True)
        if self.plan.protocol:
            return self._protocol_run(resume)
        return self._trials(resume)

    # -- a learning agent -------------------------------------------------------------------------------------------
    def _protocol_run(self, resume: bool) -> list[dict[str, Any]]:
        from trainers.launch import loggers, one_thread
        from trainers.runner import ProtocolRun, RunHooks

        one_thread()  # the updates between a person's trials, as fast as coplay train's

        # The recorder is made when the run starts playing, from the seats it plays (a resume's are rebuilt), and
        # told by the run what a resume plays again.
        hooks = RunHooks(on_rest=self.on_rest, on_trial_start=self.on_trial_start, on_trial_end=self.on_trial_end,
                         recorder=lambda seats: self._recorder(resume, seats), loggers=loggers(self.out))  # fmt: skip
        if resume:
            run = ProtocolRun.resume(self.out, progress=self.progress, env=self.env, seats=self.humans, hooks=hooks,
                                     checkpoint_every_trial=True)  # fmt: skip
        else:
            from trainers.protocol import load_protocol

            protocol = load_protocol(self.plan.protocol or "")
            run = ProtocolRun(protocol, {**self.humans, **self._agent(protocol)}, env=self.env, seed=self.plan.seed,
                              out=self.out, partner_specs=self.plan.humans, progress=self.progress, hooks=hooks,
                              checkpoint_every_trial=True)  # fmt: skip
            # Written once everything has loaded, and checkpointed before the first trial: a session stopped from
            # here on is resumed, and a bad agent or protocol leaves no folder that looks like a session.
            self.plan.save(self.out)
            run.checkpoint()
        self.seats = dict(run.seats)
        self.history = run.history
        return run.run()

    def _agent(self, protocol: Any) -> dict[str, Partner]:
        from trainers.checkpoint import trainer_from_dict
        from trainers.config import named_config
        from trainers.launch import check_start
        from trainers.sac import SACTrainer

        plan, seat = self.plan, self.plan.other_seat
        assert seat is not None  # a plan with a protocol has one person
        checkpoint = check_start(protocol, seat=seat, start=plan.agent, given_as="agent =")
        if checkpoint is not None and plan.agent is not None:
            agent, _ = trainer_from_dict(checkpoint, plan.agent)  # the file check_start read
            agent.set_compile(plan.compile)
        else:
            run_settings = {"buffer_size": protocol.buffer_size, "compile": plan.compile}
            config = named_config(protocol.learner, protocol.sac, run_settings)
            agent = SACTrainer(config, seat=seat, maze=self.env.config, name="sac")
        return {seat: agent}

    # -- a fixed partner, or two people -----------------------------------------------------------------------------
    def _trials(self, resume: bool) -> list[dict[str, Any]]:
        from coplay.play import iter_trials
        from partners.registry import make_partner

        plan, seats = self.plan, dict(self.humans)
        if plan.other_seat is not None:
            seats[plan.other_seat] = make_partner(plan.partner or "", self.env.config, seat=plan.other_seat)
        self.seats = seats
        if not resume:
            self.plan.save(self.out)  # once the partner has loaded: a bad one leaves no folder like a session
        recorder = self._recorder(resume, seats)
        if resume:  # the trials recorded complete stand; the first one missing is played next
            from coplay.play.recording import summaries

            done = [t.entry for t in summaries(self.record).trials if t.complete and t.entry["seed"] == plan.seed]
            self.history = [_row(e["run_trial"], e["score"], e["success"], e["frames"], e["start_corner"])
                            for e in sorted(done, key=lambda e: e["run_trial"])]  # fmt: skip
        first = len(self.history)
        for result in iter_trials(self.env, seats, plan.trials - first, recorder=recorder, seed=plan.seed,
                                  first_trial=first, on_trial_start=self.on_trial_start):  # fmt: skip
            row = _row(result.trial, result.score, result.success, result.frames, result.start_corner)
            self.history.append(row)
            self._write_trials()
            if self.on_trial_end is not None:
                self.on_trial_end(row)
        return self.history

    def _write_trials(self) -> None:
        text = io.StringIO(newline="")
        writer = csv.DictWriter(text, fieldnames=list(self.history[0]))
        writer.writeheader()
        writer.writerows(self.history)
        write_atomic(self.out / "trials.csv", text.getvalue())

    def _recorder(self, resume: bool, seats: Mapping[str, Partner]) -> Any:
        from coplay.play.recording import Recorder

        return Recorder(self.record, config=self.env.config, partners=seats, participant=self.plan.participant,
                        notes=self.plan.notes, append=resume, durable=True)  # fmt: skip


def _row(trial: int, score: int, success: bool, frames: int, start_corner: int | None) -> dict[str, Any]:
    """A trial's row in the history and trials.csv, named as a protocol run's rows are ("play": nobody learns)."""
    return {"kind": "play", "trial": trial, "score": score, "success": success, "frames": frames,
            "start_corner": start_corner}  # fmt: skip
