import numpy as np
import pytest
import torch

import coplay

torch.set_num_threads(1)  # tiny networks: more threads only contend on these 2-core machines


def pytest_collection_modifyitems(config, items):
    """The files that hold a slow test first: pytest-xdist hands each worker whole files (``--dist loadfile``,
    so a module's fixtures run once) in this order, and a long file handed out last keeps one core busy alone."""
    slow_files = {item.path for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: item.path not in slow_files)  # stable: within a file, the order as written


@pytest.fixture
def env():
    e = coplay.parallel_env()
    yield e
    e.close()


def play_actions(env, actions_by_frame, **reset_kwargs):
    """Reset, then step through a list of (theta_action, phi_action); return the stacked observations."""
    obs, _ = env.reset(**reset_kwargs)
    out = [obs["tilt_x"]]
    for ax, ay in actions_by_frame:
        if not env.agents:
            break
        obs, *_ = env.step({"tilt_x": np.array([ax], np.float32), "tilt_y": np.array([ay], np.float32)})
        out.append(obs["tilt_x"])
    return np.stack(out)


def rest_state(x, y, theta=0.0, phi=0.0, xd=0.0, yd=0.0):
    return [x, y, xd, yd, theta, phi, 0.0, 0.0]
