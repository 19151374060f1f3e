"""The people's side of a browser session: what each seat's page is told to do, and waiting for the people.

Each seat moves through the phases of ``coplay.web.messages.Phase``: ``waiting`` (for Space), ``waiting_partner``
(ready, the other person is not), ``countdown``, ``playing``, then ``waiting`` again, a ``rest`` between a
protocol's blocks, and ``done``. This module is that machine and nothing else: it knows the seats' links, the
session's stop and its trial number, not the game. ``WebSession`` runs the game around it.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from typing import Any

from coplay.clock.timing import COUNTDOWN_BEEPS, DEFAULT_TIMING
from coplay.physics.paced_tray import Stopped
from coplay.web.messages import Cue, Phase, ServerMessage
from partners.link import SeatLink

READY_POLL = 0.05  # s: how often a waiting session looks at its pages


class SeatPhases:
    """The phase of every seat of one session, told to its page whenever it changes.

    Args:
        links: each person's seat's link to its page.
        trials: the session's trials (None with a protocol, whose blocks decide), shown with every phase.
        stop: set when the server stops; a wait then raises ``Stopped``.
    """

    def __init__(self, links: Mapping[str, SeatLink], trials: int | None, stop: threading.Event) -> None:
        self.links, self.trials, self.stop = dict(links), trials, stop
        self.trial = 0  # the trial in progress (or next), from 0
        self._phases = {seat: self._phase("waiting", "Getting the session ready") for seat in self.links}
        self._connections: dict[str, int] = {}  # each seat's page connection when the trial in progress started
        self._wake = threading.Event()

    def of(self, seat: str) -> Phase:
        """``seat``'s phase as its page was last told it."""
        return self._phases[seat]

    def as_json(self) -> dict[str, dict[str, Any]]:
        return {seat: phase.to_json() for seat, phase in self._phases.items()}

    def _phase(self, phase: Any, message: str) -> Phase:
        return Phase(phase=phase, trial=self.trial, trials=self.trials, message=message)

    def set(self, seat: str, phase: str, message: str) -> None:
        """Move ``seat`` to ``phase`` and tell its page (once: an unchanged phase is not sent again)."""
        if self._phases[seat].phase != phase or self._phases[seat].message != message:
            self._phases[seat] = self._phase(phase, message)
            self.links[seat].send(self._phases[seat])

    def set_all(self, phase: str, message: str) -> None:
        for seat in self.links:
            self.set(seat, phase, message)

    def broadcast(self, message: ServerMessage) -> None:
        for link in self.links.values():
            link.send(message)

    def poke(self) -> None:
        """A page connected or asked to go on: look now rather than at the next poll."""
        self._wake.set()

    def fault(self) -> str | None:
        """``"disconnected"`` when a page that started the trial went away, or came back (a reload can reconnect
        before the old socket is seen to close); None while every one is there. The paced tray asks every frame."""
        for seat, link in self.links.items():
            if not link.connected or link.connection != self._connections.get(seat):
                return "disconnected"
        return None

    def wait_for_people(self, phase: str, message: str) -> None:
        """Wait until every seat's page is connected and has asked to go on (raises ``Stopped`` if stopped).

        The asks are used up here and at each trial's end, so a Space pressed during a trial does not start the next.
        """
        while True:
            if self.stop.is_set():
                raise Stopped("the server is stopping")
            ready = {seat: link.connected and link.ready.is_set() for seat, link in self.links.items()}
            if all(ready.values()):
                for link in self.links.values():
                    link.ready.clear()
                return
            for seat in self.links:
                if ready[seat]:
                    self.set(seat, "waiting_partner", "Waiting for the other player")
                else:
                    self.set(seat, phase, message)
            self._wake.wait(READY_POLL)
            self._wake.clear()

    def start_trial(self, trial: int) -> None:
        """Wait for the people, count down as the lab's cue does, and move every seat to ``playing``.

        A page that goes during the countdown is waited for again: no trial is played without it.
        """
        self.trial = trial
        shown = trial + 1
        gap = DEFAULT_TIMING.cue_gap
        while True:
            self.wait_for_people("waiting", f"Press Space (or tap Start) for trial {shown}")
            # The pages that asked for the trial are the ones that play it: one that goes or comes back from
            # here on ends it as disconnected.
            self._connections = {seat: link.connection for seat, link in self.links.items()}
            self.set_all("countdown", f"Trial {shown}: get ready")
            self.broadcast(Cue(kind="countdown"))
            if self.stop.wait(COUNTDOWN_BEEPS * gap):  # the beeps a gap apart, then the trial
                raise Stopped("the server is stopping")
            if self.fault() is None:
                break
        self.set_all("playing", f"Trial {shown}")

    def end_trial(self) -> None:
        """The trial's end: its cue, and the asks made during it used up."""
        self.broadcast(Cue(kind="end"))
        for link in self.links.values():
            link.ready.clear()

    def rest(self) -> None:
        self.wait_for_people("rest", "A rest. Press Space (or tap Start) when you are ready to go on")
