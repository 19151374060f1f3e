"""Play: what a game between two seats needs, and nothing about any particular player.

- ``coplay.play.partner``: the ``Partner`` protocol, ``PartnerBase`` and the typed seams around it;
- ``coplay.play.trials``: ``run_trials`` / ``iter_trials``, the one loop that plays any two partners;
- ``coplay.play.recording``: ``Recorder`` and ``load()``, the one recording format (loads pyarrow: import it
  yourself);
- ``coplay.play.single_seat``: ``SingleSeatEnv``, one seat as a Gymnasium env with a partner in the other;
- ``coplay.play.seat_vector``: ``SeatVectorEnv``, the same for N worlds as a Gymnasium ``VectorEnv``.
"""

from coplay.play.partner import Transition
from coplay.play.trials import Summary, TrialResult, iter_trials, partner_seed, run_trials, transition

__all__ = ["Summary", "TrialResult", "Transition", "iter_trials", "partner_seed", "run_trials", "transition"]
