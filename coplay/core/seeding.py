"""One way to derive seeds: a distinct, reproducible seed for any tuple of integers."""

from __future__ import annotations

import numpy as np


def derive_seed(seed: int, *words: int) -> int:
    """A 32-bit seed for the stream named by ``words`` under ``seed`` (``numpy.random.SeedSequence`` mixing).

    ``derive_seed(run_seed, trial, seat_index)`` differs for every trial and
    seat and is the same on every machine.
    """
    return int(np.random.SeedSequence([seed, *words]).generate_state(1)[0])
