"""A seat's live link to a browser page: the latest intent, whether the page is there and ready, and its clock.

The game thread and the web server's event loop share a ``SeatLink``: the server puts what a page sent (already
checked by ``coplay.web.messages``), the game's ``BrowserHuman`` takes the latest intent at each control frame.
Nothing here waits for the page: an intent that has not arrived by a frame leaves the last one standing.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from coplay.env import check_seat

# How the server reaches a page from any thread: one of the web app's typed messages (coplay.web.messages,
# above this layer, so it is Any here), or None to tell the page another page has taken its seat.
Sender = Callable[[Any], None]


@dataclass(frozen=True)
class Intent:
    """An intent as it arrived. Times are this machine's wall clock (s since the epoch)."""

    angle: float  # rad, the page's handheld angle about the seat's axis
    device: str  # keyboard, mouse, touch, gamepad or tilt
    event_time: float  # when the page took it, in our clock (the page's clock less its measured offset)
    arrival: float  # when it arrived here
    seq: int  # its number on this link, from 1
    offset: float  # s: the page's clock less ours, as measured when it arrived (event_time is corrected by it)


class SeatLink:
    """One seat's link. Thread-safe: the server's loop writes, the game thread reads."""

    def __init__(self, seat: str, clock: Callable[[], float] = time.time) -> None:
        self.seat, self.clock = check_seat(seat), clock
        self._lock = threading.Lock()
        self._intent: Intent | None = None
        self._taken = 0  # the seq of the intent the last take() returned
        self._seq = 0
        self._sender: Sender | None = None
        self._connection = 0  # counts connections, so a late detach of a replaced page changes nothing
        self.ready = threading.Event()  # the person asked for the next trial
        self.left_at: float | None = None  # time.monotonic() when the last page went away (None: none has yet)
        self.offset = 0.0  # s: the page's clock minus ours, from the ping with the shortest round trip
        self.round_trip = float("inf")

    # -- the page's side (the server's event loop) ----------------------------------------------------------------
    def attach(self, sender: Sender) -> int:
        """A page connected; ``sender(message)`` sends it a message from any thread. Returns the connection's id."""
        with self._lock:
            self._connection += 1
            self._sender = sender
            self.ready.clear()  # a page that comes back asks again before a trial starts
            self._intent, self._taken = None, self._seq  # and starts level: its first intent is its own
            self.offset, self.round_trip = 0.0, float("inf")
            return self._connection

    def detach(self, connection: int) -> None:
        """The page of ``connection`` went away (unless another page has replaced it since)."""
        with self._lock:
            if connection != self._connection:
                return
            self._sender = None
            self.ready.clear()
            self.left_at = time.monotonic()

    def put_intent(self, angle: float, device: str, page_time_ms: float) -> Intent:
        """Keep ``angle`` (already checked) as the latest intent; it arrived now."""
        arrival = self.clock()
        with self._lock:
            self._seq += 1
            self._intent = Intent(angle, device, page_time_ms / 1e3 - self.offset, arrival, self._seq, self.offset)
            return self._intent

    def put_ready(self) -> None:
        self.ready.set()

    def put_pong(self, sent: float, page_time_ms: float) -> None:
        """A ping sent at ``sent`` (our clock) came back with the page's clock: keep the best clock offset."""
        now = self.clock()
        round_trip = now - sent
        with self._lock:
            if 0 <= round_trip <= self.round_trip:
                self.round_trip = round_trip
                self.offset = page_time_ms / 1e3 - (sent + now) / 2

    # -- the game's side ------------------------------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._sender is not None

    @property
    def connection(self) -> int:
        """The number of the page's connection (a page that came back, or another that took over, has a new one)."""
        return self._connection

    @property
    def sender(self) -> Sender | None:
        """How to reach the page connected now (None when there is none)."""
        return self._sender

    def take(self) -> tuple[Intent | None, bool]:
        """The latest intent (None before the first) and whether it is new since the last take()."""
        with self._lock:
            intent = self._intent
            fresh = intent is not None and intent.seq != self._taken
            if intent is not None:
                self._taken = intent.seq
            return intent, fresh

    def send(self, message: Any) -> bool:
        """Send ``message`` to the page if one is connected; whether one was."""
        sender = self._sender
        if sender is None:
            return False
        sender(message)
        return True
