"""What a page may say to ``coplay serve``, checked before anything reads it.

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
from dataclasses import dataclass
from typing import Any

MAX_MESSAGE_BYTES = 1024
# rad: the most a handheld angle may be. A hand tilts a tray well under 90 degrees; the page itself clamps the
# intent to the much smaller ``PAGE_MAX_INTENT``, so anything beyond this is not a person's input.
MAX_INTENT = math.pi / 2
PAGE_MAX_INTENT = 0.6  # rad: where the page's keys, drag and stick top out (k_p = 2 gives a full command at 0.5)
HAND_RATE = 1.5  # rad/s: how fast a held key tilts the page's handheld angle (0.4 s from level to the top)
# ms since the epoch: 2001 to 2286. A page's clock outside this is broken, whatever its offset from ours.
PAGE_TIME_RANGE = (1e12, 1e13)
DEVICES = ("keyboard", "mouse", "touch", "gamepad", "tilt")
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


ClientMessage = IntentMessage | ReadyMessage | PongMessage
KEYS = {"intent": {"type", "angle", "t", "device"}, "ready": {"type"}, "pong": {"type", "id", "t"}}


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
    if kind == "pong":
        ping = data["id"]
        if isinstance(ping, bool) or not isinstance(ping, int) or not 0 <= ping <= MAX_PING_ID:
            raise MessageError("bad_value", "id must be the ping's id, an integer >= 0")
        return PongMessage(ping, page_time)
    device = data["device"]
    if device not in DEVICES:
        raise MessageError("bad_value", f"device must be one of {list(DEVICES)}, got {device!r}"[:200])
    return IntentMessage(_number(data, "angle", -MAX_INTENT, MAX_INTENT), page_time, device)
