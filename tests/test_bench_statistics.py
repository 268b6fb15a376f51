"""The benchmarks' interval statistics against independent references.

Wilson and Welch against scipy (``binomtest(...).proportion_ci(method="wilson")``,
``ttest_ind(equal_var=False).confidence_interval``), the group bootstrap against the exact bootstrap
distribution of a tiny problem enumerated by brute force, and the sweep's per-seed Student-t
summary against ``scipy.stats.t.interval``.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy import stats

from iocgym.benchmarks.common import group_bootstrap_interval, welch_interval, wilson_interval
from iocgym.benchmarks.parallel import summarize_seeds


@pytest.mark.parametrize("level", [0.95, 0.9, 0.99])
def test_wilson_matches_scipy_over_counts_and_levels(level):
    z = stats.norm.ppf(0.5 + level / 2)
    for n in (1, 2, 5, 13, 40, 1000):
        for k in sorted({0, 1, n // 3, n // 2, n - 1, n}):
            ref = stats.binomtest(k, n).proportion_ci(confidence_level=level, method="wilson")
            lo, hi = wilson_interval(k, n, z=z)
            assert lo == pytest.approx(ref.low, abs=1e-12) and hi == pytest.approx(ref.high, abs=1e-12), (k, n)
    # the default z is the two-sided 95 % normal quantile
    ref = stats.binomtest(17, 23).proportion_ci(confidence_level=0.95, method="wilson")
    np.testing.assert_allclose(wilson_interval(17, 23), (ref.low, ref.high), atol=1e-7)


@pytest.mark.parametrize("sizes, scales", [((2, 2), (1.0, 1.0)), ((3, 12), (0.2, 5.0)), ((25, 6), (3.0, 0.1))])
@pytest.mark.parametrize("level", [0.95, 0.8])
def test_welch_matches_scipy_ttest_ind_unequal_variances(sizes, scales, level):
    rng = np.random.default_rng(sum(sizes))
    a, b = rng.normal(1.0, scales[0], sizes[0]), rng.normal(-0.5, scales[1], sizes[1])
    ref = stats.ttest_ind(a, b, equal_var=False).confidence_interval(confidence_level=level)
    diff, lo, hi = welch_interval(a, b, level=level)
    assert diff == pytest.approx(a.mean() - b.mean(), abs=1e-12)
    assert lo == pytest.approx(ref.low, rel=1e-10) and hi == pytest.approx(ref.high, rel=1e-10)


# A tiny problem whose bootstrap distribution is enumerated: 5 groups of unequal sizes, so the pooled rate
# (hits over samples of a draw) differs from the mean of the groups' rates. The quantiles below sit inside
# atoms of the exact distribution with at least 0.007 probability to spare on either side, over 6 sd of
# the empirical CDF with 20,000 draws, so the percentile interval hits them exactly.
SIZES, HITS = (3, 3, 3, 5, 5), (2, 2, 3, 3, 2)


def _samples(sizes, hits, label_offset=0):
    h = np.concatenate([[1] * k + [0] * (s - k) for s, k in zip(sizes, hits)])
    g = np.repeat(np.arange(len(sizes)) + label_offset, sizes)
    return h, g


def _exact_quantiles(level, fixed=(0, 0)):
    """Brute force: every one of the 5^5 equally likely draws of 5 groups with replacement, plus ``fixed``
    (samples, hits) of a stratum with a single group (always drawn whole)."""
    rates = [(sum(HITS[i] for i in d) + fixed[1]) / (sum(SIZES[i] for i in d) + fixed[0])
             for d in itertools.product(range(len(SIZES)), repeat=len(SIZES))]
    values, counts = np.unique(np.round(rates, 12), return_counts=True)
    cdf = np.cumsum(counts) / counts.sum()
    tail = (1 - level) / 2
    return values[np.searchsorted(cdf, tail)], values[np.searchsorted(cdf, 1 - tail)]


@pytest.mark.parametrize("level, seed", [(0.95, 0), (0.95, 5), (0.8, 0)])
def test_group_bootstrap_equals_the_enumerated_bootstrap_quantiles(level, seed):
    hits, groups = _samples(SIZES, HITS)
    lo, hi = group_bootstrap_interval(hits, groups, seed=seed, n_boot=20000, level=level)
    want = _exact_quantiles(level)
    assert (lo, hi) == (pytest.approx(want[0], abs=1e-9), pytest.approx(want[1], abs=1e-9))
    if level == 0.95:  # the numbers, by hand: 11/23 and 14/17
        assert (lo, hi) == (pytest.approx(11 / 23), pytest.approx(14 / 17))


def test_group_bootstrap_pools_a_single_group_stratum_without_resampling_it():
    hits, groups = _samples(SIZES, HITS)
    hits = np.r_[hits, [1, 0, 0, 0, 0, 0]]  # stratum 1: one group of 6 samples, 1 hit
    groups = np.r_[groups, np.full(6, 99)]
    strata = np.r_[np.zeros(sum(SIZES), int), np.ones(6, int)]
    lo, hi = group_bootstrap_interval(hits, groups, strata=strata, seed=1, n_boot=20000)
    want = _exact_quantiles(0.95, fixed=(6, 1))
    assert (lo, hi) == (pytest.approx(want[0], abs=1e-9), pytest.approx(want[1], abs=1e-9))
    assert (lo, hi) == (pytest.approx(12 / 29), pytest.approx(15 / 23))


def test_seed_summary_is_the_student_t_interval_over_the_finite_seeds():
    values = [1.0, float("nan"), 2.5, "n/a", 4.0, 7.5]
    rows = [{"agent": "a", "seed": s, "M": 5, "score": v, "train time (s)": 10.0 + s ** 2,
             "err": {1: 0.5, 4: 0.9}.get(s, "")} for s, v in enumerate(values)]
    out = summarize_seeds(rows, ["agent", "seed", "M", "score", "train time (s)", "err"], [], per_agent=True)
    (row,) = out.rows
    x = np.array([1.0, 2.5, 4.0, 7.5])  # NaN and n/a cells are left out: df = 3
    lo, hi = stats.t.interval(0.95, df=3, loc=x.mean(), scale=stats.sem(x))
    assert row["seeds"] == 6 and row["M"] == 5  # an identifier equal in every seed stays whole
    assert row["score"] == pytest.approx(x.mean()) and row["score sd"] == pytest.approx(np.std(x, ddof=1))
    assert (row["score ci95 low"], row["score ci95 high"]) == (pytest.approx(lo), pytest.approx(hi))
    assert row["train time (s)"] == pytest.approx(np.median(10.0 + np.arange(6) ** 2))  # timing: the median
    assert "train time (s) ci95 low" not in row
    # two finite seeds are enough for an interval (df = 1, the 97.5 % quantile 12.706)
    lo, hi = stats.t.interval(0.95, df=1, loc=0.7, scale=stats.sem([0.5, 0.9]))
    assert row["err"] == pytest.approx(0.7)
    assert (row["err ci95 low"], row["err ci95 high"]) == (pytest.approx(lo), pytest.approx(hi))
    assert hi - 0.7 == pytest.approx(12.706204736 * 0.2)  # sd 0.2 sqrt(2), over sqrt(2) seeds
