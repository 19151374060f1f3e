"""Which condition (or order of conditions) a participant arriving at an online study plays.

Between subjects, a participant gets a condition with the fewest participants *counted*: those who completed it,
and those playing it now within their time limit. Drop-outs (gone, timed out, excluded) are not counted, so they do
not unbalance the study. Within subjects, a participant gets one of the orders of a balanced Latin square
(Williams' design: each condition first equally often, and each follows each other equally often), counted the
same way. A tie is broken by the study's seed and the arrival's number, so the same arrivals give the same
assignments, and the assignment is recorded with the participant.
"""

from __future__ import annotations

import random
from collections.abc import Mapping, Sequence


def williams_orders(n: int) -> list[tuple[int, ...]]:
    """A balanced Latin square's rows for ``n`` conditions: ``n`` orders for even ``n``, ``2n`` for odd (each row and
    its reverse), so that every condition is first once per ``n`` rows and follows every other equally often."""
    if n < 1:
        raise ValueError(f"a Latin square needs at least one condition, got {n}")
    first, low, high = [0], 1, n - 1
    while len(first) < n:  # 0, 1, n-1, 2, n-2, ...
        first.append(low)
        low += 1
        if len(first) < n:
            first.append(high)
            high -= 1
    rows = [tuple((c + shift) % n for c in first) for shift in range(n)]
    if n % 2:
        rows += [tuple(reversed(row)) for row in rows]
    return rows


def least_counted(choices: Sequence[str], counted: Mapping[str, int], *, seed: int, arrival: int) -> str:
    """The choice with the fewest ``counted``, a tie broken by ``seed`` and ``arrival`` (the participant's number in
    the order of arrival, from 0)."""
    if not choices:
        raise ValueError("nothing to assign")
    fewest = min(counted.get(c, 0) for c in choices)
    tied = [c for c in choices if counted.get(c, 0) == fewest]
    return random.Random(f"coplay-online:{seed}:{arrival}").choice(tied)


def order_name(order: Sequence[int], conditions: Sequence[str]) -> str:
    """How a within-subjects order is named where it is recorded and counted: its conditions, in order."""
    return " > ".join(conditions[k] for k in order)
