"""The page protocol of ``coplay serve``, both ways: what a page may say, checked, and what the server says.

The server sends a page only the ``ServerMessage`` types below (``to_json()`` is the frame). Numbers the page
needs (its input limits, the countdown's beeps) travel in the ``Welcome``, so the page holds no copies of them.
The channel's close codes (``CloseCode``) are needed before any welcome comes: the page imports them from a module
the server builds from that enum (``close_codes_module``).

Every message from a browser is untrusted: it is parsed here into one of a few frozen types or refused with a
``MessageError`` that names what was wrong. A refused message changes nothing (the game, the link, the
recording); the server answers it with an error frame and logs it. The checks:

- at most ``MAX_MESSAGE_BYTES`` of UTF-8 JSON, one object with a known ``type`` and exactly its keys;
- no NaN or Infinity (Python's ``json`` would accept both; a browser's JSON never holds them), and numbers that
  overflow a float (``1e999``) are refused too;
- an intent's angle within +-``MAX_INTENT`` rad, its page timestamp a plausible time in ms since the epoch, its
  device one of ``DEVICES``.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from enum import IntEnum
from typing import Any, ClassVar, Literal

MAX_MESSAGE_BYTES = 1024
# rad: the most a handheld angle may be. A hand tilts a tray well under 90 degrees; the page itself clamps the
# intent to the much smaller ``PAGE_MAX_INTENT``, so anything beyond this is not a person's input.
MAX_INTENT = math.pi / 2
PAGE_MAX_INTENT = 0.6  # rad: where the page's keys, drag and stick top out (k_p = 2 gives a full command at 0.5)
HAND_RATE = 1.5  # rad/s: how fast a held key tilts the page's handheld angle (0.4 s from level to the top)
# ms since the epoch: 2001 to 2286. A page's clock outside this is broken, whatever its offset from ours.
PAGE_TIME_RANGE = (1e12, 1e13)
DEVICES = ("keyboard", "mouse", "touch", "gamepad", "tilt", "bot")  # bot: coplay.web.bots, no person
MAX_PING_ID = 2**53


class MessageError(ValueError):
    """A message from a page that is refused; ``code`` is the error frame's ``error``."""

    def __init__(self, code: str, detail: str) -> None:
        super().__init__(f"{code}: {detail}")
        self.code, self.detail = code, detail


@dataclass(frozen=True)
class IntentMessage:
    """The person's handheld angle about their axis (rad), when the page took it (ms since the epoch), and how."""

    angle: float
    page_time: float
    device: str


@dataclass(frozen=True)
class ReadyMessage:
    """The person is ready for the next trial (Space, Enter, a tap, a gamepad button)."""


@dataclass(frozen=True)
class PongMessage:
    """The answer to the server's ping ``id``, with the page's clock (ms since the epoch) when it answered."""

    id: int
    page_time: float


@dataclass(frozen=True)
class VisibilityMessage:
    """The page was hidden (another tab, a minimised window) or shown again (Page Visibility), at ``page_time``."""

    hidden: bool
    page_time: float


ClientMessage = IntentMessage | ReadyMessage | PongMessage | VisibilityMessage
KEYS = {"intent": {"type", "angle", "t", "device"}, "ready": {"type"}, "pong": {"type", "id", "t"},
        "visibility": {"type", "hidden", "t"}}  # fmt: skip


def _no_constant(name: str) -> Any:
    raise MessageError("bad_number", f"{name} is not a number JSON allows")


def _number(data: dict[str, Any], key: str, low: float, high: float) -> float:
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MessageError("bad_value", f"{key} must be a number, got {type(value).__name__}")
    try:
        number = float(value)
    except OverflowError:
        raise MessageError("bad_value", f"{key} is too large to be a number") from None
    if not math.isfinite(number):
        raise MessageError("bad_value", f"{key} must be finite, got {number}")
    if not low <= number <= high:
        raise MessageError("out_of_range", f"{key} must lie in [{low:g}, {high:g}], got {number:g}")
    return number


def parse(text: str | bytes) -> ClientMessage:
    """The message in ``text`` (one WebSocket frame), or ``MessageError``."""
    size = len(text.encode() if isinstance(text, str) else text)
    if size > MAX_MESSAGE_BYTES:
        raise MessageError("too_big", f"a message is at most {MAX_MESSAGE_BYTES} bytes, got {size}")
    try:
        data = json.loads(text, parse_constant=_no_constant)
    except MessageError:
        raise
    except (ValueError, RecursionError) as error:  # JSONDecodeError, bad UTF-8, an int of 5,000 digits
        raise MessageError("bad_json", f"not valid JSON ({error})") from None
    if not isinstance(data, dict):
        raise MessageError("bad_message", f"a message is a JSON object, got {type(data).__name__}")
    kind = data.get("type")
    if not isinstance(kind, str) or kind not in KEYS:
        raise MessageError("unknown_type", f"type must be one of {sorted(KEYS)}, got {kind!r}"[:200])
    wanted = KEYS[kind]
    if set(data) != wanted:
        extra, missing = sorted(set(data) - wanted), sorted(wanted - set(data))
        raise MessageError("bad_message", f"a {kind} message has keys {sorted(wanted)}; extra {extra}, missing "
                                          f"{missing}"[:300])  # fmt: skip
    if kind == "ready":
        return ReadyMessage()
    page_time = _number(data, "t", *PAGE_TIME_RANGE)
    if kind == "visibility":
        if not isinstance(data["hidden"], bool):
            raise MessageError("bad_value", "hidden must be true or false")
        return VisibilityMessage(data["hidden"], page_time)
    if kind == "pong":
        ping = data["id"]
        if isinstance(ping, bool) or not isinstance(ping, int) or not 0 <= ping <= MAX_PING_ID:
            raise MessageError("bad_value", "id must be the ping's id, an integer >= 0")
        return PongMessage(ping, page_time)
    device = data["device"]
    if device not in DEVICES:
        raise MessageError("bad_value", f"device must be one of {list(DEVICES)}, got {device!r}"[:200])
    return IntentMessage(_number(data, "angle", -MAX_INTENT, MAX_INTENT), page_time, device)


# -- what the server says to a page ----------------------------------------------------------------------------


@dataclass(frozen=True)
class _ServerMessage:
    type: ClassVar[str]

    def to_json(self) -> dict[str, Any]:
        """The frame the page receives: ``{"type": ..., field: value, ...}``."""
        return {"type": self.type, **asdict(self)}


@dataclass(frozen=True)
class InputLimits:
    """How the page turns keys, drags, sticks and tilts into intents, and how often it may send them."""

    max_intent: float = PAGE_MAX_INTENT  # rad: where the page's input tops out
    hand_rate: float = HAND_RATE  # rad/s: how fast a held key tilts the handheld angle
    max_messages_per_s: float = 100.0  # the page's own budget; the server drops intents beyond twice this
    heartbeat_s: float = 0.1  # s: an unchanged intent is sent again this often


@dataclass(frozen=True)
class Countdown:
    """The beeps before a trial, as the lab plays them (``LabTiming``): ``beeps`` of ``beep_s``, ``gap`` apart."""

    beeps: int
    gap: float  # s
    beep_s: float  # s


@dataclass(frozen=True)
class Welcome(_ServerMessage):
    """The first frame on a connection: the session, the seat, the maze to draw, and the page's numbers."""

    type: ClassVar[str] = "welcome"
    session: str
    seat: str
    human_seats: list[str]
    partner: str  # who plays the other seat, in words
    protocol: str | None
    trials: int | None  # without a protocol, the session's trials
    server_time: float  # s since the epoch
    maze: dict[str, Any]  # the geometry the page draws (MazeConfig's fields of it)
    input: InputLimits = field(default_factory=InputLimits)
    countdown: Countdown | None = None


@dataclass(frozen=True)
class Phase(_ServerMessage):
    """What the seat's person is to do now: wait, count down, play, rest, or nothing more (done)."""

    type: ClassVar[str] = "phase"
    phase: Literal["waiting", "waiting_partner", "countdown", "playing", "rest", "done"]
    trial: int
    trials: int | None
    message: str


@dataclass(frozen=True)
class State(_ServerMessage):
    """The tray's state at a frame: ``t`` (s since the epoch), ``s`` (the 8 numbers of ``STATE_NAMES``)."""

    type: ClassVar[str] = "state"
    t: float
    s: list[float]
    frame: int
    trial: int


@dataclass(frozen=True)
class Cue(_ServerMessage):
    """A sound: the countdown before a trial (its beeps as the welcome's ``countdown``), or the trial's end."""

    type: ClassVar[str] = "cue"
    kind: Literal["countdown", "end"]


@dataclass(frozen=True)
class Status(_ServerMessage):
    """How the session stands after a trial (``coplay.live.summary.TrialSummary``), and its line to show."""

    type: ClassVar[str] = "status"
    trial: int
    score: int
    success: bool
    successes: int
    trials_done: int
    input_latency_ms: float | None
    late_frames: int
    line: str


@dataclass(frozen=True)
class Ping(_ServerMessage):
    """A clock probe: the page answers with a ``pong`` carrying ``id`` and its own clock."""

    type: ClassVar[str] = "ping"
    id: int
    server_time: float


@dataclass(frozen=True)
class ErrorFrame(_ServerMessage):
    """A message of the page's was refused (``error`` is ``MessageError.code``) or dropped (``too_frequent``)."""

    type: ClassVar[str] = "error"
    error: str
    detail: str


@dataclass(frozen=True)
class Measured(_ServerMessage):
    """An online study's entry check: the round trip to this server, measured by pings (the median, in ms)."""

    type: ClassVar[str] = "measured"
    round_trip_ms: float
    samples: int


ServerMessage = Welcome | Phase | State | Cue | Status | Ping | ErrorFrame | Measured


# -- how the server closes a page's channel ----------------------------------------------------------------------


class CloseCode(IntEnum):
    """Why the server closed a page's channel: the WebSocket close code, and its ``reason`` in words.

    Each one ends the page's connection for good, since reconnecting cannot help; the page reconnects after any
    other close. The server closes with ``reason`` as the close frame's reason, and the page shows it.
    """

    reason: str

    UNKNOWN = 4004, "no such session or seat"
    HOST = 4400, "this server does not answer to that name"
    TOKEN = 4401, "a valid token is required"
    ORIGIN = 4403, "a page of another site may not connect to this server"
    REPLACED = 4409, "another page took this seat"
    POLICY = 1008, "too many messages refused"
    TOO_BIG = 1009, "a message was too big"
    FULL = 4503, "this server is full: try again when a session has ended"
    NEXT = 4300, "this part of the study is over: on to the next"  # the page goes to its study's next step

    def __new__(cls, code: int, reason: str = "") -> CloseCode:
        member = int.__new__(cls, code)
        member._value_ = code
        member.reason = reason
        return member


def close_codes_module() -> str:
    """The ES module the page takes its close codes from (``/static/codes.js``), built from ``CloseCode``.

    It exports ``FINAL_CLOSES``, a ``Map`` from each code to its reason, written as a JSON literal: the page holds no
    copy of a number, and a test can read the module back.
    """
    reasons = [[int(code), code.reason] for code in CloseCode]
    return (
        "// coplay serve's close codes, generated from coplay.web.messages.CloseCode: edit that, not this.\n"
        "// Each ends the connection for good, with what to say when the close frame gives no reason.\n"
        f"export const FINAL_CLOSES = new Map({json.dumps(reasons)});\n"
        "// An online study's page goes on to its study's next step after this one.\n"
        f"export const NEXT_STEP = {int(CloseCode.NEXT)};\n"
    )
