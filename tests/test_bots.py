"""coplay bots against a real coplay serve on loopback: a bot plays its persona's trials frame for frame as
``coplay play`` does, so that the web path is shown not to change the game, and many bots play at once."""

import asyncio
import math

import numpy as np
import pytest

from coplay.benchmark.stats import bootstrap_ci
from coplay.core.config import MazeConfig
from coplay.env import MazeEnv
from coplay.play import run_trials
from coplay.play.recording import load
from coplay.web.bots import Bot, persona_seed, run_bots
from partners import make_partner
from partners.scripted import ScriptedHuman
from tests.browser import Server

pytestmark = [pytest.mark.timeout(300), pytest.mark.slow]
PERSONA, SEED = "P3", 5


class AsTheBot(ScriptedHuman):
    """The persona as bot ``bot_seed`` seeds it: its k-th trial from ``persona_seed(bot_seed, k)``; its intents kept."""

    def __init__(self, persona, bot_seed, config):
        super().__init__(persona, config=config)
        self.bot_seed, self.started, self.intents = bot_seed, 0, []

    def reset(self, seat, *, seed=None):
        super().reset(seat, seed=persona_seed(self.bot_seed, self.started))
        self.started += 1
        self.intents.append([])

    def act(self, observation):
        action = super().act(observation)
        self.intents[-1].append(self._intent)
        return action


def local_twin(bot_seed, trials, config):
    """``coplay play`` of the persona next to scripted:expert, seeded as the server and the bot seed theirs."""
    person = AsTheBot(PERSONA, bot_seed, config)
    expert = make_partner("scripted:expert", config, seat="tilt_x")
    return run_trials(MazeEnv(config), {"tilt_x": expert, "tilt_y": person}, trials, seed=SEED), person.intents


def test_bots_play_the_trials_coplay_play_plays_frame_for_frame_and_score_alike(tmp_path):
    bots, trials, frames = 8, 2, 40
    config = MazeConfig(max_frames=frames)
    args = ["--partner", "scripted:expert", "--trials", str(trials), "--max-frames", str(frames), "--seed", str(SEED)]
    with Server(tmp_path, *args) as server:
        reports = asyncio.run(run_bots([Bot(server.url, PERSONA, seed=k) for k in range(bots)]))
    web_scores, local_scores, web_wins, local_wins, exact, late = [], [], [], [], 0, 0
    for k, report in enumerate(reports):
        assert report.closed == "done" and len(report.trials) == trials and report.extra_delay == 0.0, report
        recording = load(tmp_path / report.session / "recording")
        local, intents = local_twin(k, trials, config)
        for web, there, played, wanted in zip(report.trials, local, recording.trials, intents, strict=True):
            inputs = played.frame_inputs("tilt_y")
            assert {row["device"] for row in inputs} == {"bot"}
            web_scores.append(web["score"])
            local_scores.append(there.score)
            web_wins.append(bool(web["success"]))
            local_wins.append(bool(there.success))
            if any(row["held"] for row in inputs):
                late += 1  # an intent came after its frame's deadline (a loaded machine): this trial went its own way
                continue
            # Frame for frame: every intent the server applied is the persona's, and the trial ends as coplay play's.
            shown = played.table.column("intent_tilt_y").to_numpy()
            assert len(shown) == len(wanted) and np.allclose(shown, wanted, rtol=0, atol=1e-12), (k, web["trial"])
            assert (web["score"], web["success"]) == (there.score, there.success)
            exact += 1
    n = bots * trials
    assert exact >= 0.75 * n, f"{late} of {n} trials had a late intent"
    # The outcomes as distributions. Paired, the differences' 90% interval lies within a tenth of a trial's success
    # and of the scores' spread (equivalence, as two one-sided tests at 5%); unpaired, the two samples of scores
    # pass the two-sample Kolmogorov-Smirnov test at 1% (its asymptotic critical distance).
    for web, local, margin in ((web_wins, local_wins, 0.1), (web_scores, local_scores, 0.1 * np.std(local_scores))):
        low, high = bootstrap_ci(np.asarray(web, float) - np.asarray(local, float), confidence=0.9)
        assert -margin < low <= high < margin, (low, high, margin, web, local)
    assert ks_distance(web_scores, local_scores) < 1.628 * math.sqrt(2 / n)


def ks_distance(a, b):
    """The largest distance between the two samples' empirical distribution functions."""
    a, b = np.sort(a), np.sort(b)
    points = np.concatenate([a, b])
    return float(
        np.max(np.abs(np.searchsorted(a, points, "right") / a.size - np.searchsorted(b, points, "right") / b.size))
    )


def test_a_bot_with_a_duration_stops_in_time_and_a_bot_for_a_full_server_says_so(tmp_path):
    with Server(tmp_path, "--partner", "zero", "--max-sessions", "1", "--max-frames", "200") as server:
        first = Bot(server.url, "expert", duration=3.0)
        second = Bot(server.url, "expert", duration=3.0)

        async def both():
            task = asyncio.create_task(first.run())
            await asyncio.sleep(1.0)  # the first has its session by now
            return await second.run(), await task

        from coplay.core.errors import ConfigError

        with pytest.raises(ConfigError, match="503"):
            asyncio.run(both())
