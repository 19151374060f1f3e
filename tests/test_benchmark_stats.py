"""The evaluation's statistics: IQM, bootstrap intervals and the probability of improvement, by their properties."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coplay.benchmark.stats import (
    bootstrap_ci,
    iqm,
    mean,
    pooled_bootstrap_ci,
    probability_of_improvement,
    stratified_bootstrap_ci,
)

# Trial scores as the maze gives them (0 to 200, whole numbers), and real-valued ones.
scores = st.lists(st.integers(0, 200), min_size=1, max_size=40)
reals = st.lists(st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False), min_size=1, max_size=40)
per_partner = st.lists(scores, min_size=1, max_size=5)
FAST = {"resamples": 300}


def trim_mean(values, proportion=0.25):
    """scipy.stats.trim_mean, written out: drop int(proportion * n) from each end of the sorted values."""
    ordered = sorted(values)
    cut = int(proportion * len(ordered))
    return float(np.mean(ordered[cut : len(ordered) - cut]))


@given(reals)
def test_iqm_lies_between_the_lowest_and_highest_score(values):
    assert min(values) - 1e-6 <= iqm(values) <= max(values) + 1e-6


@given(st.floats(-1e6, 1e6), st.integers(1, 50))
def test_iqm_of_a_constant_sample_is_that_constant(value, n):
    assert iqm([value] * n) == pytest.approx(value)


@given(reals)
def test_iqm_follows_scipys_trim_mean(values):
    assert iqm(values) == pytest.approx(trim_mean(values), rel=1e-9, abs=1e-6)


def test_iqm_is_the_mean_of_the_middle_half():
    assert iqm(range(8)) == 3.5  # drops 0, 1 and 6, 7
    assert iqm([0, 0, 0, 100, 100, 100, 1000, -1000]) == 50.0
    assert iqm([1, 2, 3]) == 2.0  # under 4 scores nothing is dropped
    # scipy.stats.trim_mean(x, 0.25)'s own values (scipy is not installed here): it cuts int(0.25 n) per end
    assert iqm([1, 2, 3, 4, 5, 6, 7, 8, 100]) == 5.0
    assert iqm([5, 1, 9, 3, 7, 200, -50]) == 5.0


@settings(max_examples=60, deadline=None)
@given(scores)
def test_the_bootstrap_interval_contains_the_point_estimate(values):
    for statistic in (mean, iqm):
        low, high = bootstrap_ci(values, statistic, **FAST)
        assert low <= statistic(values) <= high


@settings(max_examples=40, deadline=None)
@given(per_partner)
def test_the_stratified_interval_contains_the_mean_over_partners(groups):
    low, high = stratified_bootstrap_ci(groups, **FAST)
    assert low <= np.mean([np.mean(g) for g in groups]) <= high


def test_the_interval_is_reproducible_and_narrows_with_more_trials():
    rng = np.random.default_rng(3)
    few, many = rng.integers(0, 200, 10), rng.integers(0, 200, 160)
    assert bootstrap_ci(few) == bootstrap_ci(few)  # the default seed: the same scores give the same interval
    assert bootstrap_ci(few, rng=1) != bootstrap_ci(few, rng=2)
    width = [high - low for low, high in (bootstrap_ci(few), bootstrap_ci(many))]
    assert width[1] < width[0] / 2


def test_each_partner_weighs_the_same_in_the_stratified_interval():
    low, high = stratified_bootstrap_ci([[0] * 50, [100, 100]])
    assert low == high == 50.0


@settings(max_examples=40, deadline=None)
@given(per_partner)
def test_a_sample_against_itself_has_probability_of_improvement_one_half(groups):
    point, (low, high) = probability_of_improvement(groups, groups, **FAST)
    assert point == pytest.approx(0.5)
    assert low <= 0.5 <= high


@settings(max_examples=40, deadline=None)
@given(per_partner, st.integers(1, 50))
def test_a_copy_shifted_past_every_score_always_improves(groups, shift):
    shifted = [[s + 201 + shift for s in g] for g in groups]
    assert probability_of_improvement(shifted, groups, **FAST) == (1.0, (1.0, 1.0))
    assert probability_of_improvement(groups, shifted, **FAST) == (0.0, (0.0, 0.0))


def test_probability_of_improvement_is_the_mann_whitney_share_of_pairs():
    point, _ = probability_of_improvement([[1, 3]], [[2, 3]])
    assert point == pytest.approx((0 + 0 + 1 + 0.5) / 4)
    point, _ = probability_of_improvement([[5], [0]], [[0], [5]])  # a win with one partner, a loss with the other
    assert point == 0.5


@pytest.mark.parametrize("bad", [[], [1.0, math.nan], [math.inf], [[1, 2], [3, 4]], ["a"]])
def test_empty_nan_and_malformed_scores_are_refused(bad):
    for call in (
        lambda: iqm(bad),
        lambda: bootstrap_ci(bad),
        lambda: stratified_bootstrap_ci([bad]),
        lambda: probability_of_improvement([bad], [[1.0]]),
        lambda: probability_of_improvement([[1.0]], [bad]),
    ):
        with pytest.raises(ValueError, match="empty|finite|numbers"):
            call()


def test_bad_options_and_mismatched_partners_are_refused():
    with pytest.raises(ValueError, match="empty"):
        stratified_bootstrap_ci([])
    with pytest.raises(ValueError, match="same partners"):
        probability_of_improvement([[1], [2]], [[1]])
    with pytest.raises(ValueError, match="confidence"):
        bootstrap_ci([1, 2], confidence=1.5)
    with pytest.raises(ValueError, match="resamples"):
        bootstrap_ci([1, 2], resamples=0)


def test_the_pooled_interval_brackets_the_pooled_statistic_and_weighs_strata_by_their_trials():
    big, small = np.arange(100.0), np.full(4, 1000.0)
    low, high = pooled_bootstrap_ci([big, small], mean, **FAST)
    assert low <= mean(np.concatenate([big, small])) <= high  # about 87, where the mean of means is about 525
    assert high < 200
    one = np.array([3.0, 9.0, 4.0, 150.0, 77.0])
    same = stratified_bootstrap_ci([one], iqm, **FAST)
    assert pooled_bootstrap_ci([one], iqm, **FAST) == same, "one stratum: the same draws, the same interval"
    with pytest.raises(ValueError, match="scores_by_stratum"):
        pooled_bootstrap_ci([], mean)
