"""Play: what a game between two seats needs, and nothing about any particular player.

- ``coplay.play.partner``: the ``Partner`` protocol, ``PartnerBase`` and the typed seams around it;
- ``coplay.play.trials``: ``run_trials`` / ``iter_trials``, the one loop that plays any two partners, and the
  rules of a trial (its start, its seeds, its result) that every loop here plays by;
- ``coplay.play.world_trials``: ``run_world_trials``, blocks of such trials played at once, as the worlds of one
  ``VectorMazeEnv``;
- ``coplay.play.recording``: ``Recorder`` and ``load()``, the one recording format (loads pyarrow: import it
  yourself);
- ``coplay.play.single_seat``: ``SingleSeatEnv``, one seat as a Gymnasium env with a partner in the other;
- ``coplay.play.seat_vector``: ``SeatVectorEnv``, the same for N worlds as a Gymnasium ``VectorEnv``.
"""

from coplay.play.partner import Transition
from coplay.play.trials import Summary, TrialResult, iter_trials, partner_seed, run_trials, transition
from coplay.play.world_trials import TrialBlock, WorldsActor, run_world_trials

__all__ = [
    "Summary",
    "TrialBlock",
    "TrialResult",
    "Transition",
    "WorldsActor",
    "iter_trials",
    "partner_seed",
    "run_trials",
    "run_world_trials",
    "transition",
]
