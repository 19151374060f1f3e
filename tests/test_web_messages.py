"""What a page may send (coplay.web.messages): every message is a checked value or a MessageError, never more."""

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coplay.web.messages import (
    DEVICES,
    MAX_INTENT,
    MAX_MESSAGE_BYTES,
    PAGE_TIME_RANGE,
    IntentMessage,
    MessageError,
    PongMessage,
    ReadyMessage,
    parse,
)
from coplay.web.rate_limit import RateLimit
from partners.link import SeatLink

NOW_MS = 1.766e12


def intent(**changes):
    return json.dumps({"type": "intent", "angle": 0.1, "t": NOW_MS, "device": "keyboard", **changes})


def test_the_three_messages_a_page_sends_parse():
    assert parse(intent()) == IntentMessage(0.1, NOW_MS, "keyboard")
    assert parse('{"type": "ready"}') == ReadyMessage()
    assert parse(json.dumps({"type": "pong", "id": 3, "t": NOW_MS})) == PongMessage(3, NOW_MS)
    assert parse(intent(angle=-MAX_INTENT)).angle == -MAX_INTENT
    for device in DEVICES:
        assert parse(intent(device=device)).device == device


@pytest.mark.parametrize(
    "text, code",
    [
        ('{"type": "intent", "angle": NaN, "t": 1766000000000, "device": "tilt"}', "bad_number"),
        ('{"type": "intent", "angle": Infinity, "t": 1766000000000, "device": "tilt"}', "bad_number"),
        ('{"type": "intent", "angle": -Infinity, "t": 1766000000000, "device": "tilt"}', "bad_number"),
        ('{"type": "intent", "angle": 1e999, "t": 1766000000000, "device": "tilt"}', "bad_value"),
        ('{"type": "intent", "angle": ' + "9" * 400 + ', "t": 1766000000000, "device": "tilt"}', "bad_value"),
        ('{"type": "intent", "angle": ' + "9" * 5000 + ', "t": 1766000000000, "device": "tilt"}', "too_big"),
        (intent(angle=2.0), "out_of_range"),
        (intent(angle=None), "bad_value"),
        (intent(angle=True), "bad_value"),
        (intent(angle="0.1"), "bad_value"),
        (intent(t=5), "out_of_range"),
        (intent(t=-NOW_MS), "out_of_range"),
        (intent(device="mind"), "bad_value"),
        (intent(device=["keyboard"]), "bad_value"),
        (intent(file="/etc/passwd"), "bad_message"),
        ('{"type": "intent", "angle": 0.1}', "bad_message"),
        ('{"type": "partner", "spec": "learned:/tmp/x.pt"}', "unknown_type"),
        ('{"type": "protocol", "name": "co-learning"}', "unknown_type"),
        ('{"type": ["ready"]}', "unknown_type"),
        ('{"angle": 0.1}', "unknown_type"),
        ("[1, 2]", "bad_message"),
        ("null", "bad_message"),
        ("{", "bad_json"),
        ("", "bad_json"),
        (b"\xff\xfe\x00", "bad_json"),
        ("[" * 100_000, "too_big"),
        ("[" * 1000 + "]" * 1000, "too_big"),
        (json.dumps({"type": "pong", "id": -1, "t": NOW_MS}), "bad_value"),
        (json.dumps({"type": "pong", "id": 1.5, "t": NOW_MS}), "bad_value"),
        ('{"type": "ready", "type": "ready", "x": 1}', "bad_message"),
        (json.dumps({"type": "ready", "pad": "x" * MAX_MESSAGE_BYTES}), "too_big"),
    ],
)
def test_bad_messages_are_refused_with_a_code_that_names_the_problem(text, code):
    with pytest.raises(MessageError) as refused:
        parse(text)
    assert refused.value.code == code
    assert refused.value.detail


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=20),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=5),
    max_leaves=12,
)
numbers = st.integers(-(10**30), 10**30) | st.floats(allow_nan=True, allow_infinity=True)


def _accepted_is_sane(message):
    if isinstance(message, IntentMessage):
        assert math.isfinite(message.angle) and abs(message.angle) <= MAX_INTENT
        assert PAGE_TIME_RANGE[0] <= message.page_time <= PAGE_TIME_RANGE[1]
        assert message.device in DEVICES
    elif isinstance(message, PongMessage):
        assert math.isfinite(message.page_time) and message.id >= 0
    else:
        assert isinstance(message, ReadyMessage)


@settings(max_examples=400, deadline=None)
@given(angle=numbers, t=numbers, device=st.sampled_from([*DEVICES, "", "x"]) | json_values)
def test_any_intent_is_finite_and_in_range_or_refused(angle, t, device):
    # Python's json writes NaN and Infinity as a browser never would: a hostile page can send them.
    text = json.dumps({"type": "intent", "angle": angle, "t": t, "device": device})
    try:
        message = parse(text)
    except MessageError:
        return
    _accepted_is_sane(message)
    assert message.angle == float(angle)


@settings(max_examples=400, deadline=None)
@given(st.dictionaries(st.sampled_from(["type", "angle", "t", "device", "id", "x"]), json_values, max_size=5)
       | json_values)  # fmt: skip
def test_any_json_is_a_sane_message_or_a_message_error(value):
    try:
        message = parse(json.dumps(value))
    except MessageError:
        return
    _accepted_is_sane(message)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2000) | st.text(max_size=2000))
def test_any_bytes_or_text_is_a_sane_message_or_a_message_error(raw):
    try:
        message = parse(raw)
    except MessageError:
        return
    _accepted_is_sane(message)


def test_a_link_keeps_the_latest_intent_and_says_whether_it_is_new():
    clock = iter([100.0, 100.5, 101.0]).__next__
    link = SeatLink("tilt_y", clock=clock)
    assert link.take() == (None, False)
    link.put_intent(0.2, "keyboard", 99_900.0)
    first, fresh = link.take()
    assert fresh and first.angle == 0.2 and first.arrival == 100.0 and first.event_time == pytest.approx(99.9)
    again, fresh = link.take()
    assert again == first and not fresh  # nothing new: the last intent stands
    link.put_intent(0.3, "tilt", 100_400.0)
    link.put_intent(0.4, "tilt", 100_900.0)
    latest, fresh = link.take()
    assert fresh and latest.angle == 0.4 and latest.seq == 3


def test_a_link_measures_the_page_clock_from_the_fastest_ping():
    now = [10.0]
    link = SeatLink("tilt_x", clock=lambda: now[0])
    now[0] = 10.4
    link.put_pong(10.0, 20_000.0)  # a slow round trip first: 0.4 s
    assert link.offset == pytest.approx(20.0 - 10.2)
    now[0] = 11.02
    link.put_pong(11.0, 21_010.0)  # a 20 ms round trip, answered when the page's clock said 21.01 s: 10 s ahead
    assert link.round_trip == pytest.approx(0.02)
    assert link.offset == pytest.approx(10.0, abs=1e-6)
    link.put_intent(0.0, "keyboard", 1e3 * 25.0)
    assert link.take()[0].event_time == pytest.approx(15.0)  # the page's 25 s is our 15 s


def test_a_replaced_page_going_away_late_does_not_take_the_seat_from_its_successor():
    link = SeatLink("tilt_y")
    old = link.attach(lambda message: None)
    new = link.attach(lambda message: None)
    link.detach(old)
    assert link.connected and link.connection == new
    link.detach(new)
    assert not link.connected


def test_a_rate_limit_allows_its_burst_then_its_rate():
    now = [0.0]
    limit = RateLimit(rate=10.0, burst=5.0, clock=lambda: now[0])
    assert [limit.allow() for _ in range(7)] == [True] * 5 + [False] * 2
    now[0] = 0.35  # 3.5 tokens later
    assert [limit.allow() for _ in range(4)] == [True] * 3 + [False]


@settings(max_examples=300, deadline=None)
@given(
    text=st.one_of(
        st.builds(lambda a, t: json.dumps({"type": "intent", "angle": a, "t": t, "device": "tilt"}), numbers, numbers),
        st.text(max_size=200),
    ),
    angle=st.floats(-0.1, 0.1),
)
def test_whatever_a_page_sends_the_person_s_command_is_finite_and_within_one(text, angle):
    import numpy as np

    from partners.browser import BrowserHuman

    link = SeatLink("tilt_y")
    human = BrowserHuman(link)
    human.reset("tilt_y")
    try:
        message = parse(text)
    except MessageError:
        message = None  # refused: it never reaches the link
    if isinstance(message, IntentMessage):
        link.put_intent(message.angle, message.device, message.page_time)
    observation = np.zeros(8, dtype=np.float32)
    observation[5] = angle  # phi, the seat's angle
    action = human.act(observation)
    assert action.shape == (1,) and np.isfinite(action[0]) and abs(float(action[0])) <= 1.0
    info = human.step_info()
    assert info["input"]["held"] is (message is None or not isinstance(message, IntentMessage))
