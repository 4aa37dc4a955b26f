"""Newcombe's paired interval against statsmodels, exact coverage by enumeration, and its symmetries."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.stats import multinomial

from dockxai.evaluation.paired import PairedTable, paired_difference, paired_difference_interval


def test_uncorrelated_pairs_give_the_independent_newcombe_interval():
    """With a*d == b*c the pairs are uncorrelated (phi = 0) and method 10 reduces to Newcombe's
    hybrid score interval for independent proportions, which statsmodels implements."""
    proportion = pytest.importorskip("statsmodels.stats.proportion")
    for a, b, c, d in [(6, 4, 9, 6), (2, 8, 3, 12), (10, 30, 20, 60), (1, 2, 4, 8)]:
        assert a * d == b * c
        table = PairedTable(a, b, c, d)
        n = table.n
        _, low, high = paired_difference_interval(table)
        reference = proportion.confint_proportions_2indep(a + b, n, a + c, n, method="newcomb", compare="diff")
        assert low == pytest.approx(reference[0], abs=1e-12)
        assert high == pytest.approx(reference[1], abs=1e-12)


def _coverage(n: int, cells: tuple[float, float, float, float]) -> float:
    """Exact coverage of the interval: the probability, over every table of n pairs, that it holds
    the true difference."""
    truth = cells[1] - cells[2]
    tables = [(a, b, c, n - a - b - c) for a, b, c in itertools.product(range(n + 1), repeat=3) if a + b + c <= n]
    holds = [low <= truth <= high for _, low, high in (paired_difference_interval(PairedTable(*t)) for t in tables)]
    return float(multinomial.pmf(np.array(tables), n, cells) @ np.array(holds, dtype=float))


@pytest.mark.parametrize("cells", [(0.3, 0.1, 0.1, 0.5), (0.05, 0.05, 0.02, 0.88), (0.6, 0.15, 0.05, 0.2)])
def test_exact_coverage_is_near_nominal(cells):
    coverage = _coverage(30, cells)
    assert 0.925 <= coverage <= 0.999, coverage  # method 10 errs on the safe side at low rates


def test_swapping_the_controllers_negates_the_interval():
    rng = np.random.default_rng(3)
    first, second = rng.random(500) < 0.05, rng.random(500) < 0.02
    forward, backward = paired_difference(first, second), paired_difference(second, first)
    assert forward["diff"] == pytest.approx(-backward["diff"])
    assert forward["diff_low"] == pytest.approx(-backward["diff_high"])
    assert forward["diff_high"] == pytest.approx(-backward["diff_low"])


def test_correlated_pairs_narrow_the_interval():
    """Two controllers that fail on the same starts differ less than their marginal rates alone
    can show: the paired interval is narrower than the independent one and holds 0."""
    rng = np.random.default_rng(0)
    shared = rng.random(1000) < 0.03
    first = shared | (rng.random(1000) < 0.005)
    second = shared.copy()
    difference, low, high = paired_difference_interval(PairedTable.of(first, second))
    independent = PairedTable(0, int(first.sum()), int(second.sum()), 1000 - int(first.sum()) - int(second.sum()))
    _, independent_low, independent_high = paired_difference_interval(independent)
    assert low <= difference <= high
    assert high - low < 0.5 * (independent_high - independent_low)


def test_identical_outcomes_differ_by_nothing():
    flags = np.r_[np.ones(20, bool), np.zeros(980, bool)]
    result = paired_difference(flags, flags)
    assert result["diff"] == 0.0
    assert result["diff_low"] <= 0.0 <= result["diff_high"]
    assert result["diff_high"] - result["diff_low"] < 0.01


def test_empty_and_mismatched_inputs():
    assert all(math.isnan(v) for v in paired_difference_interval(PairedTable(0, 0, 0, 0)))
    with pytest.raises(ValueError, match="equal 1-D shapes"):
        PairedTable.of(np.zeros(3, bool), np.zeros(4, bool))
