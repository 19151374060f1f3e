"""The statistics of an evaluation, as rliable (Agarwal et al. 2021) and marl-eval report them, in numpy alone.

- ``iqm``: the interquartile mean, the mean of the middle 50% of the scores. It follows
  ``scipy.stats.trim_mean(scores, 0.25)``, which rliable calls: sort, drop ``floor(n / 4)`` scores from each end,
  average the rest (no fractional weights, so for n < 4 it is the plain mean).
- ``bootstrap_ci``: the percentile bootstrap interval of a statistic of one sample.
- ``stratified_bootstrap_ci``: the interval of the mean over partners of each partner's statistic, resampling
  the trials within each partner (rliable's stratified bootstrap, the partners its tasks), so every partner
  weighs the same however many trials it has.
- ``probability_of_improvement``: the mean over partners of P(X > Y) + P(X = Y) / 2 over all pairs of an X
  trial and a Y trial (the Mann-Whitney U statistic over n m), with its stratified-bootstrap interval.

Every bootstrap draws from a generator seeded with ``DEFAULT_SEED`` unless given one, so the same scores give
the same interval on every run and machine, and files written from them are reproducible. Empty input and
scores that are not finite (NaN, inf) raise ``ValueError`` naming what was given.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

__all__ = [
    "CONFIDENCE",
    "DEFAULT_SEED",
    "RESAMPLES",
    "bootstrap_ci",
    "iqm",
    "mean",
    "pooled_bootstrap_ci",
    "probability_of_improvement",
    "stratified_bootstrap_ci",
]

DEFAULT_SEED = 0
RESAMPLES = 2000
CONFIDENCE = 0.95

# A statistic reduces along ``axis`` as numpy's reductions do: the bootstrap hands it all resamples at once.
Statistic = Callable[..., Any]
Rng = np.random.Generator | int | None


def scores_array(scores: Any, what: str = "scores") -> np.ndarray:
    """``scores`` as a 1-D float64 array; ValueError naming ``what`` if it is empty, not 1-D or not finite.

    Args:
        scores: a flat sequence of numbers.
        what: what they are, for the message.

    Returns:
        The scores as a 1-D float64 array.

    Raises:
        ValueError: scores that are not numbers, not flat, empty, or not finite (NaN, inf).
    """
    try:
        array = np.asarray(scores, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be numbers, got {scores!r}") from None
    if array.ndim != 1:
        raise ValueError(f"{what} must be a flat sequence of numbers, got shape {array.shape}")
    if array.size == 0:
        raise ValueError(f"{what} is empty: a statistic needs at least one score")
    bad = ~np.isfinite(array)
    if bad.any():
        raise ValueError(f"{what} must be finite numbers; {int(bad.sum())} of {array.size} are not: {array[bad][:5]}")
    return array


def _groups(scores_by_partner: Sequence[Any], what: str) -> list[np.ndarray]:
    if len(scores_by_partner) == 0:
        raise ValueError(f"{what} is empty: give each partner's scores")
    return [scores_array(s, f"{what}[{i}]") for i, s in enumerate(scores_by_partner)]


def _rng(rng: Rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    return np.random.default_rng(DEFAULT_SEED if rng is None else rng)


def _check_options(confidence: float, resamples: int) -> None:
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must lie strictly between 0 and 1, got {confidence}")
    if resamples < 1:
        raise ValueError(f"resamples must be at least 1, got {resamples}")


def mean(scores: Any, axis: int | None = None) -> Any:
    """The mean score (along ``axis``, for the bootstrap's resamples).

    Args:
        scores: the scores (unchecked: ``np.mean`` as it is).
        axis: the axis to reduce along; None reduces all.

    Returns:
        The mean (an array of means along ``axis``).
    """
    return np.mean(scores, axis=axis)


def iqm(scores: Any, axis: int | None = None) -> Any:
    """The interquartile mean: sort, drop ``floor(n / 4)`` scores from each end, average the rest.

    The convention of ``scipy.stats.trim_mean(scores, 0.25)``, which rliable uses: it always lies between the
    lowest and highest score, and is the mean for n < 4 or a constant sample. With ``axis`` it reduces along that
    axis (the bootstrap's resamples); without, the scores are first checked (ValueError for empty or NaN).

    Args:
        scores: the scores; without ``axis``, a flat sequence of finite numbers.
        axis: the axis to reduce along (the scores unchecked); None: the flat scores, checked.

    Returns:
        The interquartile mean (an array of them along ``axis``).

    Raises:
        ValueError: without ``axis``, scores that are empty, not flat, or not finite.

    Examples:
        >>> from coplay.benchmark.stats import iqm
        >>> float(iqm([0, 10, 20, 30, 200]))  # floor(5 / 4) = 1 score dropped from each end: the mean of 10, 20, 30
        20.0
    """
    if axis is None:
        array = scores_array(scores)
        axis = 0
    else:
        array = np.asarray(scores, dtype=np.float64)
    n = array.shape[axis]
    cut = n // 4
    ordered = np.sort(array, axis=axis)
    middle = np.take(ordered, np.arange(cut, n - cut), axis=axis)
    return np.mean(middle, axis=axis)


def _resampled(scores: np.ndarray, resamples: int, generator: np.random.Generator) -> np.ndarray:
    """``resamples`` rows, each the 1-D ``scores`` drawn with replacement to their own size: [resamples, size]."""
    return scores[generator.integers(0, scores.size, size=(resamples, scores.size))]


def _interval(values: np.ndarray, confidence: float) -> tuple[float, float]:
    tail = (1 - confidence) / 2 * 100
    low, high = np.percentile(values, [tail, 100 - tail])
    return float(low), float(high)


def bootstrap_ci(
    scores: Any,
    statistic: Statistic = mean,
    confidence: float = CONFIDENCE,
    resamples: int = RESAMPLES,
    rng: Rng = None,
) -> tuple[float, float]:
    """The percentile-bootstrap ``confidence`` interval (low, high) of ``statistic`` of ``scores``.

    ``resamples`` samples of the scores' size are drawn with replacement; the interval holds the middle
    ``confidence`` of their statistics. ``statistic`` reduces along an ``axis`` keyword (``mean``, ``iqm``,
    ``np.median``). ``rng``: a Generator or a seed; by default ``DEFAULT_SEED``, so the interval is reproducible.

    Args:
        scores: one sample's scores, a flat sequence of finite numbers.
        statistic: reduces along its ``axis`` keyword (default ``mean``).
        confidence: the interval's coverage, strictly between 0 and 1 (default 0.95).
        resamples: bootstrap resamples, >= 1 (default 2,000).
        rng: a ``numpy.random.Generator`` or a seed (default ``DEFAULT_SEED``: the same interval every run).

    Returns:
        ``(low, high)``.

    Raises:
        ValueError: scores that are empty, not flat or not finite, a ``confidence`` outside (0, 1), or
            ``resamples`` < 1.
    """
    _check_options(confidence, resamples)
    resampled = _resampled(scores_array(scores), resamples, _rng(rng))
    return _interval(np.asarray(statistic(resampled, axis=1), dtype=np.float64), confidence)


def stratified_bootstrap_ci(
    scores_by_partner: Sequence[Any],
    statistic: Statistic = mean,
    confidence: float = CONFIDENCE,
    resamples: int = RESAMPLES,
    rng: Rng = None,
) -> tuple[float, float]:
    """The interval of the mean over partners of each partner's ``statistic``, resampling trials within partners.

    Each resample draws every partner's trials with replacement from that partner's own trials (the strata), so
    each partner keeps its number of trials and all partners weigh the same in the mean. The point estimate it
    brackets is ``mean([statistic(s) for s in scores_by_partner])``.

    Args:
        scores_by_partner: each partner's trial scores, each a flat sequence of finite numbers.
        statistic: reduces along its ``axis`` keyword (default ``mean``).
        confidence: the interval's coverage, strictly between 0 and 1 (default 0.95).
        resamples: bootstrap resamples, >= 1 (default 2,000).
        rng: a ``numpy.random.Generator`` or a seed (default ``DEFAULT_SEED``: the same interval every run).

    Returns:
        ``(low, high)``.

    Raises:
        ValueError: no partners, a partner's scores empty, not flat or not finite, a ``confidence`` outside
            (0, 1), or ``resamples`` < 1.
    """
    _check_options(confidence, resamples)
    groups = _groups(scores_by_partner, "scores_by_partner")
    generator = _rng(rng)
    total = np.zeros(resamples)
    for group in groups:
        total += np.asarray(statistic(_resampled(group, resamples, generator), axis=1), dtype=np.float64)
    return _interval(total / len(groups), confidence)


def pooled_bootstrap_ci(
    scores_by_stratum: Sequence[Any],
    statistic: Statistic = mean,
    confidence: float = CONFIDENCE,
    resamples: int = RESAMPLES,
    rng: Rng = None,
) -> tuple[float, float]:
    """rliable's interval of an aggregate: the ``statistic`` of all trials pooled, resampling within strata.

    Each resample draws every stratum's trials (a seed and a partner, say) with replacement from its own, then
    pools them; a stratum weighs by its number of trials. The point estimate it brackets is
    ``statistic(concatenate(scores_by_stratum))``.

    Args:
        scores_by_stratum: each stratum's trial scores, each a flat sequence of finite numbers.
        statistic: reduces along its ``axis`` keyword (default ``mean``).
        confidence: the interval's coverage, strictly between 0 and 1 (default 0.95).
        resamples: bootstrap resamples, >= 1 (default 2,000).
        rng: a ``numpy.random.Generator`` or a seed (default ``DEFAULT_SEED``: the same interval every run).

    Returns:
        ``(low, high)``.

    Raises:
        ValueError: no strata, a stratum's scores empty, not flat or not finite, a ``confidence`` outside
            (0, 1), or ``resamples`` < 1.
    """
    _check_options(confidence, resamples)
    groups = _groups(scores_by_stratum, "scores_by_stratum")
    generator = _rng(rng)
    pooled = np.concatenate([_resampled(group, resamples, generator) for group in groups], axis=1)
    return _interval(np.asarray(statistic(pooled, axis=1), dtype=np.float64), confidence)


def _wins(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """1 where x_i > y_j, 0.5 where they tie, 0 where x_i < y_j: the Mann-Whitney kernel of every pair."""
    return (x[:, None] > y[None, :]) + 0.5 * (x[:, None] == y[None, :])


def probability_of_improvement(
    x_by_partner: Sequence[Any],
    y_by_partner: Sequence[Any],
    confidence: float = CONFIDENCE,
    resamples: int = RESAMPLES,
    rng: Rng = None,
) -> tuple[float, tuple[float, float]]:
    """P(X > Y): the mean over partners of P(x > y) + P(x = y) / 2 over every pair of an X and a Y trial with
    that partner, and its stratified-bootstrap ``confidence`` interval; ((point, (low, high))).

    ``x_by_partner[i]`` and ``y_by_partner[i]`` are two agents' trial scores with partner i (their numbers of
    trials may differ). 0.5 means neither is better, 1 that X beats Y in every pair. The bootstrap resamples X's
    and Y's trials within each partner independently, as rliable does.

    Args:
        x_by_partner: agent X's trial scores with each partner.
        y_by_partner: agent Y's trial scores with the same partners, in the same order.
        confidence: the interval's coverage, strictly between 0 and 1 (default 0.95).
        resamples: bootstrap resamples, >= 1 (default 2,000).
        rng: a ``numpy.random.Generator`` or a seed (default ``DEFAULT_SEED``: the same interval every run).

    Returns:
        ``(point, (low, high))``: P(X > Y), in [0, 1], and its interval.

    Raises:
        ValueError: no partners, a partner's scores empty, not flat or not finite, X and Y with different
            numbers of partners, a ``confidence`` outside (0, 1), or ``resamples`` < 1.
    """
    _check_options(confidence, resamples)
    xs, ys = _groups(x_by_partner, "x_by_partner"), _groups(y_by_partner, "y_by_partner")
    if len(xs) != len(ys):
        raise ValueError(f"x_by_partner has {len(xs)} partners but y_by_partner {len(ys)}: give the same partners")
    generator = _rng(rng)
    point, total = 0.0, np.zeros(resamples)
    for x, y in zip(xs, ys, strict=True):
        wins = _wins(x, y)
        point += float(wins.mean())
        # A resample is a count of how often each trial was drawn; its P is counts_x @ wins @ counts_y / (n m).
        counts_x = generator.multinomial(x.size, np.full(x.size, 1 / x.size), size=resamples)
        counts_y = generator.multinomial(y.size, np.full(y.size, 1 / y.size), size=resamples)
        total += ((counts_x @ wins) * counts_y).sum(axis=1) / (x.size * y.size)
    low, high = _interval(total / len(xs), confidence)
    return point / len(xs), (low, high)
