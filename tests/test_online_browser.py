"""One participant's whole path through an online study in headless Chromium, with the keyboard alone: the entry
check, the consent checkbox, the instructions, the practice, the blocks, the questionnaires, the debrief, the
completion code and the redirect to the recruitment site."""

import re
import shutil
import sqlite3
from pathlib import Path

import pytest

from tests.browser import Server, browser, wait_phase

DEMO = Path(__file__).resolve().parent.parent / "examples" / "online" / "demo"
PROLIFIC = "https://app.prolific.com/submissions/complete"


@pytest.fixture(scope="module")
def chromium():
    with browser() as launched:
        yield launched


def play_step(page) -> None:
    """Press Space and steer with the arrow keys until the server sends the page on from the game."""
    wait_phase(page, "waiting")
    page.keyboard.press("Space")
    wait_phase(page, "playing", timeout=30)
    turn = 0
    while "/s/" in page.url:
        key = ("ArrowRight", "ArrowLeft")[turn % 2]
        page.keyboard.down(key)
        page.wait_for_timeout(400)
        page.keyboard.up(key)
        turn += 1
        if "/s/" in page.url and phase(page) == "waiting":
            page.keyboard.press("Space")  # the next trial of the same block
    page.wait_for_selector("form")


def phase(page) -> str | None:
    """The game page's phase, or None while the page is going on to the next step (the server sent it on)."""
    from playwright.sync_api import Error

    try:
        return page.evaluate("window.coplay && window.coplay.phase")
    except Error as error:  # the page navigated between the check of its address and this
        if "context was destroyed" not in str(error) and "navigat" not in str(error):
            raise
        return None


def answer_with_keys(page, presses: int) -> None:
    """Answer the questionnaire shown with the keyboard alone: each slider moved ``presses`` steps right, each
    Likert scale given its ``presses``-th point, each text typed; Tab from item to item, Enter to submit."""
    items = page.eval_on_selector_all("fieldset.item", "els => els.map(e => e.className.split(' ')[1].slice(5))")
    for number, kind in enumerate(items):
        if number:
            page.keyboard.press("Tab")
        focused = page.evaluate("document.activeElement.type || document.activeElement.tagName")
        assert focused in ("range", "radio", "textarea"), (kind, focused)
        if kind == "slider":
            for _ in range(presses):
                page.keyboard.press("ArrowRight")
        elif kind == "likert":
            page.keyboard.press("Space")  # the first point, then along the scale
            for _ in range(presses - 1):
                page.keyboard.press("ArrowRight")
        else:
            page.keyboard.type("steady hands")
    page.keyboard.press("Tab")
    assert page.evaluate("document.activeElement.type") == "submit"
    with page.expect_navigation():
        page.keyboard.press("Enter")


@pytest.mark.timeout(300)
def test_one_participant_walks_the_whole_study_with_the_keyboard_alone(chromium, tmp_path):
    folder = tmp_path / "study"
    shutil.copytree(DEMO, folder)
    study = folder / "study.toml"
    study.write_text(study.read_text().replace("max_frames = 100", "max_frames = 10")
                     .replace("trials_per_block = 3", "trials_per_block = 1"))  # fmt: skip
    out = tmp_path / "out"
    with Server(out, "--study", str(study)) as server:
        page = chromium.new_page(viewport={"width": 900, "height": 700})
        errors, refused = [], []
        page.on("pageerror", lambda error: errors.append(str(error)))
        page.on("console", lambda m: refused.append(m.text) if "Content Security Policy" in m.text else None)
        page.route(f"{PROLIFIC}*", lambda route: route.fulfill(body="<p id=done>back at the platform</p>",
                                                                 content_type="text/html"))  # fmt: skip
        page.goto(f"{server.url}?PROLIFIC_PID=web01&STUDY_ID=demo&SESSION_ID=s1")

        page.wait_for_selector("#check-connection[data-state=ok]")  # the server's pings answered
        assert page.is_disabled("#continue")
        page.keyboard.press("ArrowLeft")
        page.keyboard.press("ArrowRight")
        assert page.evaluate("document.activeElement.id") == "continue"
        with page.expect_navigation():
            page.keyboard.press("Enter")

        assert page.evaluate("document.activeElement.id") == "agree"  # consent: the box first
        page.keyboard.press("Space")
        page.keyboard.press("Tab")
        with page.expect_navigation():
            page.keyboard.press("Enter")
        assert "How to play" in page.inner_text("article")  # instructions
        with page.expect_navigation():
            page.keyboard.press("Enter")

        play_step(page)  # the practice, then the first block, then its questionnaire
        if page.query_selector("fieldset.item") is None:
            play_step(page)
        assert "mental" in page.inner_text("form").lower()
        answer_with_keys(page, 2)  # the NASA-TLX after block 1: each slider from 50 to 60
        play_step(page)  # block 2
        answer_with_keys(page, 3)  # the NASA-TLX at the end: 65
        answer_with_keys(page, 5)  # the partner questionnaire: trust 5, a comment
        assert "Thank you" in page.inner_text("article")  # the debrief
        with page.expect_navigation():
            page.keyboard.press("Enter")
        code = page.inner_text("#code")
        assert re.fullmatch(r"[0-9A-F]{10}", code)
        page.wait_for_url(f"{PROLIFIC}?cc={code}", timeout=15_000)  # the redirect carries the code
        assert page.inner_text("#done") == "back at the platform"
        assert errors == [] and refused == []
    with sqlite3.connect(out / "study.sqlite") as db:
        ((state, stored),) = db.execute("select state, completion_code from participants where id = 'web01'")
        answers = dict(((o, i), v) for o, i, v in db.execute("select occasion, item, value from answers"))
        trials = db.execute("select kind, count(*) from trials where complete group by kind").fetchall()
        consent = db.execute("select detail from events where kind = 'consented'").fetchall()
    assert (state, stored) == ("completed", code)
    condition = next(o for o, _ in answers if o.endswith("block 1")).removesuffix(" block 1")
    assert answers[(f"{condition} block 1", "mental_demand")] == '{"value": 60.0}'
    assert answers[("end", "frustration")] == '{"value": 65.0}'
    assert answers[("end", "trust")] == '{"value": 5}' and answers[("end", "comments")] == '{"value": "steady hands"}'
    assert dict(trials) == {"practice": 1, "play": 2} and len(consent) == 1
