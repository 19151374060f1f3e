"""Agents as another library would hand them to ``coplay evaluate`` (``tests.example_policy:steer``).

``steer`` is a plain function from the observation to the action: the maze strategy for the ``tilt_x`` seat,
written against the state's layout alone. The rest are the other shapes an agent may take, and the ways one
can be wrong.
"""

import numpy as np

from coplay.core.config import MazeConfig
from partners.waypoint import THETA, WaypointController, WaypointGains, p_law, target_tilt

GAINS, CONFIG = WaypointGains(), MazeConfig()


def steer(observation):
    """tilt_x's action: drive theta toward the tilt the maze strategy wants, by the paper's P-law."""
    target = target_tilt(observation, "tilt_x", CONFIG, GAINS)
    return np.array([p_law(target, float(observation[THETA]), CONFIG.human_gain)], dtype=np.float32)


def make_agent(seat, config):
    """A factory: coplay passes the seat and the task's config."""
    return WaypointController(config)


class Agent(WaypointController):
    """A Partner class: made with the config it asks for."""

    def __init__(self, config=None):
        super().__init__(config)
        self.name = "example-agent"


ready = WaypointController()  # a Partner object, used as it is


class Policies:
    hold = staticmethod(lambda observation: np.zeros(1, dtype=np.float32))


def broken(observation):
    """Diverges: a NaN action, which must stop the evaluation rather than reach the tray."""
    return np.array([np.nan], dtype=np.float32)


def two_actions(observation):
    return np.zeros(2, dtype=np.float32)


def not_a_partner():
    return 42


def needs_three(a, b, c):
    return a


NOT_CALLABLE = 3


def variadic(*args, **kwargs):
    """A callable of *args alone, as a torch module's __call__ is: a policy, not a factory."""
    return steer(*args)
