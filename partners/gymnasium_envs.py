"""The tasks as Gymnasium envs: ``gymnasium.make("coplay/maze-paper-v1", partner="scripted:expert")``.

``import coplay`` registers every task of ``coplay.TASKS`` as ``coplay/<task id>``, with the single-seat env
(``SingleSeatEnv``) as its entry point and the seat-vector env (``SeatVectorEnv``) as its vector entry point, so
``gymnasium.make_vec("coplay/maze-paper-v1", num_envs=8, vectorization_mode="vector_entry_point")`` steps 8 mazes in
one call. The other seat's partner is a spec (``partners.make_partner``'s), so a registered env is made from strings
alone, as a spec must be.
"""

from __future__ import annotations

from typing import Any

from coplay.env import other_seat
from coplay.play.seat_vector import SeatVectorEnv
from coplay.play.single_seat import SingleSeatEnv
from coplay.tasks import get_task
from partners.registry import make_partner

DEFAULT_PARTNER = "scripted:expert"  # the paper's expert: an env that a new agent can learn the task next to


def single_seat_env(
    task: str, partner: str = DEFAULT_PARTNER, seat: str = "tilt_x", **env_kwargs: Any
) -> SingleSeatEnv:
    """``seat`` of ``task``'s maze for the agent, the partner ``partner`` (a spec) in the other seat.

    Args:
        task: a task id of ``coplay.TASKS`` (``"maze-paper-v1"``).
        partner: the other seat's partner, as ``partners.make_partner`` reads it.
        seat: the agent's seat, ``"tilt_x"`` or ``"tilt_y"``.
        **env_kwargs: ``MazeEnv``'s other keywords (``render_mode``, ``render_size``).

    Returns:
        The env, a ``gymnasium.Env``.

    Raises:
        ConfigError: an unknown task, seat or partner kind.

    Examples:
        >>> import gymnasium, coplay
        >>> env = gymnasium.make("coplay/maze-paper-v1", partner="scripted:expert", seat="tilt_x")
        >>> env.spec.id, env.observation_space.shape
        ('coplay/maze-paper-v1', (8,))
        >>> observation, info = env.reset(seed=0)
        >>> env.close()
    """
    config = get_task(task).config
    return SingleSeatEnv(make_partner(partner, config, seat=other_seat(seat)), seat=seat, config=config, **env_kwargs)


def seat_vector_env(
    num_envs: int, task: str, partner: str = DEFAULT_PARTNER, seat: str = "tilt_x", threads: int | None = None
) -> SeatVectorEnv:
    """``seat`` of ``num_envs`` mazes of ``task`` for the agent, ``partner`` (a spec) in the other seat of each.

    Args:
        num_envs: how many mazes.
        task: a task id of ``coplay.TASKS``.
        partner: the other seat's partner, as ``partners.make_partner`` reads it (``batched_partner``: a learned
            agent is one forward for all worlds, a scripted or adaptive persona or the waypoint baseline one array
            call, any other one partner per world).
        seat: the agent's seat.
        threads: the vector env's worker threads (None: its default).

    Returns:
        The env, a ``gymnasium.vector.VectorEnv``.

    Examples:
        >>> import gymnasium, coplay
        >>> envs = gymnasium.make_vec("coplay/maze-paper-v1", num_envs=4, vectorization_mode="vector_entry_point")
        >>> observations, infos = envs.reset(seed=0)
        >>> observations.shape
        (4, 8)
        >>> envs.close()
    """
    from partners.batched import batched_partner  # a learned partner loads torch: only when asked for

    config = get_task(task).config
    others = batched_partner(partner, num_envs, seat=other_seat(seat), config=config)
    return SeatVectorEnv(num_envs, others, seat=seat, config=config, threads=threads)
