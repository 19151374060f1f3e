"""The baseline partners, the partner specs of the command line, and run_trials."""

import numpy as np
import pytest

import coplay
from coplay.play import run_trials
from partners import PERSONAS, Partner, Random, WaypointController, Zero, make_partner
from tests.forked_imports import run_forked


def test_partners_follow_the_protocol():
    for partner in (Zero(), Random(seed=1), WaypointController()):
        assert isinstance(partner, Partner)
        partner.reset("tilt_x", seed=3)
        action = partner.act(np.zeros(8, np.float32))
        assert action.shape == (1,) and -1 <= action[0] <= 1


def test_random_is_reproducible_from_its_reset_seed():
    a, b = Random(), Random()
    a.reset("tilt_y", seed=9)
    b.reset("tilt_y", seed=9)
    assert [a.act(None)[0] for _ in range(5)] == [b.act(None)[0] for _ in range(5)]


def test_waypoint_tilts_its_own_axis_toward_the_ball_target():
    ctrl = WaypointController()
    ctrl.reset("tilt_y")
    # Ball on the goal side west of the goal: phi must go positive to roll it east (+x).
    obs = np.array([0.05, -0.14, 0, 0, 0, 0, 0, 0], np.float32)
    assert ctrl.act(obs)[0] > 0
    ctrl.reset("tilt_x")
    # Ball north of the goal: theta must go positive to roll it south (-y).
    obs = np.array([0.17, 0.0, 0, 0, 0, 0, 0, 0], np.float32)
    assert ctrl.act(obs)[0] > 0
    with pytest.raises(ValueError, match="unknown seat"):
        ctrl.reset("tilt_q")


def test_partner_specs():
    assert isinstance(make_partner("zero"), Zero)
    noisy = make_partner("waypoint:noise=0.2")
    assert isinstance(noisy, WaypointController) and noisy.noise == 0.2
    for bad, message in [
        ("wizard", "unknown partner kind 'wizard'"),
        ("waypoint:noise", "key=value"),
        ("waypoint:noise=loud", "noise must be a float"),
        ("random:seed=3", r"unknown option\(s\) \['seed'\]; it takes none"),
        ("scripted:", "name a persona"),
        ("proxy:", "give the proxy file"),
    ]:
        with pytest.raises(ValueError, match=message):
            make_partner(bad)


def test_run_trials_feeds_observe_and_checks_the_seats():
    class Counting(Zero):
        def __init__(self):
            self.transitions = []

        def observe(self, transition):
            self.transitions.append(transition)

    env = coplay.parallel_env()
    counting = Counting()
    results = run_trials(env, {"tilt_x": counting, "tilt_y": Zero()}, 2)
    assert [r.frames for r in results] == [200, 200]
    assert len(counting.transitions) == 400
    last = counting.transitions[-1]
    assert last["seat"] == "tilt_x" and last["truncated"] and last["reward"] == -1.0
    with pytest.raises(ValueError, match=r"missing \['tilt_y'\]"):
        run_trials(env, {"tilt_x": Zero()}, 1)
    one = Zero()
    with pytest.raises(ValueError, match="cannot fill both seats"):
        run_trials(env, {"tilt_x": one, "tilt_y": one}, 1)
    with pytest.raises(TypeError, match=r"lacks \['name', 'reset', 'act'\]"):
        run_trials(env, {"tilt_x": Zero(), "tilt_y": object()}, 1)


def test_a_seeded_run_played_in_pieces_is_the_run_played_at_once():
    env = coplay.parallel_env()

    def pair():
        return {"tilt_x": make_partner("scripted:novice"), "tilt_y": make_partner("scripted:intermediate")}

    whole = run_trials(env, pair(), 5, seed=7)
    pieces = run_trials(env, pair(), 2, seed=7) + run_trials(env, pair(), 3, seed=7, first_trial=2)
    assert pieces == whole
    assert [r.start_corner for r in whole] == [0, 1, 2, 0, 1]
    assert len({r.score for r in whole}) > 1, "the trials differ, so equality means something"


def test_a_partner_needs_only_name_reset_and_act(tmp_path):
    """The optional hooks (observe, step_info, describe) have defaults, recording included."""
    from coplay.play.recording import Recorder, load

    class Minimal:
        name = "minimal"

        def reset(self, seat, *, seed=None):
            pass

        def act(self, observation):
            return np.full(1, 0.1, np.float32)

    env = coplay.parallel_env()
    partners = {"tilt_x": Minimal(), "tilt_y": Zero()}
    run_trials(env, partners, 1, recorder=Recorder(tmp_path / "m", config=env.config, partners=partners), seed=0)
    rec = load(tmp_path / "m")
    assert rec.seats["tilt_x"] == {"kind": "Minimal", "name": "minimal"}
    assert (rec.trials[0].to_pandas()["action_tilt_x"] == np.float32(0.1)).all()


FIRST_IMPORTS = [
    "coplay",
    "coplay.env",
    "coplay.play.recording",
    "coplay.play",
    "coplay.cli",
    "partners",
    "partners.replay",
    "partners.proxy",
    "partners.learned",
    "trainers",
    "trainers.runner",
    "coplay.cli.train",
    "trainers.torchrl_env",
    "coplay.analysis.testdrive_output",
    "coplay.analysis.crossplay_output",
    "coplay.analysis.report",
]
PROJECT = ("coplay", "partners", "trainers")
# Third-party packages the project's modules import, loaded once before the forks so that no child pays for them.
# None of them imports a project module (checked), so an import cycle, which can only run through the project's
# own modules, is met in a child as in a fresh interpreter.
THIRD_PARTY = ("numpy", "pandas", "pyarrow", "pyarrow.parquet", "mujoco", "torch", "tensordict", "tensordict.nn",
               "torchrl", "torchrl.envs", "torchrl.modules", "torchrl.objectives", "torchrl.collectors",
               "torchrl.data", "gymnasium", "pettingzoo")  # fmt: skip


@pytest.fixture(scope="module")
def first_imports():
    """Each module imported first among the project's, in its own forked child of one fresh interpreter."""
    statements = [f"import {module}" for module in FIRST_IMPORTS]
    done = run_forked(statements, preload=THIRD_PARTY, absent=PROJECT)
    return {module: done[f"import {module}"]["error"] for module in FIRST_IMPORTS}


@pytest.mark.parametrize("module", FIRST_IMPORTS)
def test_every_module_imports_first(module, first_imports):
    """No import cycle: each module can be the first one a program imports."""
    assert first_imports[module] == "", first_imports[module]


def test_a_persona_draw_meets_a_new_person_each_trial_by_the_trials_seed():
    from partners.persona_draw import PersonaDraw

    draw = make_partner("personas:S1,S2,P3", coplay.MazeConfig(), seat="tilt_y")
    assert isinstance(draw, PersonaDraw)
    met = []
    for seed in range(30):
        draw.reset("tilt_y", seed=seed)
        met.append(draw.describe()["name"])
    assert set(met) == {"S1", "S2", "P3"}
    again = PersonaDraw(["S1", "S2", "P3"])
    for seed, name in enumerate(met):
        again.reset("tilt_y", seed=seed)
        assert again.current.name == name
    assert len({p.name for p in make_partner("personas:all", coplay.MazeConfig(), seat="tilt_x").people}) == len(
        PERSONAS
    )


@pytest.mark.parametrize(("spec", "named"), [("personas:", "name the personas"), ("personas:S1,zorro", "zorro")])
def test_a_bad_persona_draw_is_named(spec, named):
    with pytest.raises(ValueError, match=named):
        make_partner(spec, coplay.MazeConfig(), seat="tilt_x")
