"""Leaf lasso and least squares from Gram statistics, against scikit-learn and numpy."""

import numpy as np
import pytest
from sklearn.linear_model import Lasso

from dockxai.trees.lasso import augmented_gram, centered_gram, fit_lasso, lasso_lower_bound, least_squares_gram


def correlated_data(seed, n=300, p=6):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, p)) @ rng.normal(size=(p, p)) + rng.normal(0, 5, size=p)
    y = X @ rng.normal(size=p) + rng.normal(size=n) + 2.0
    return X, y


def objective(X, y, intercept, coef, regression_lambda, baseline_sse, weights):
    return np.sum((y - intercept - X @ coef) ** 2) / baseline_sse + regression_lambda * np.abs(coef) @ weights


@pytest.mark.parametrize("seed, regression_lambda", [(0, 1e-3), (1, 0.05), (2, 0.5)])
def test_lasso_matches_sklearn(seed, regression_lambda):
    X, y = correlated_data(seed)
    baseline = 40.0
    fit = fit_lasso(augmented_gram(X, y), regression_lambda=regression_lambda, baseline_sse=baseline)
    # sklearn minimizes SSE / (2 n) + alpha ||coef||_1: ours scaled by baseline / (2 n).
    reference = Lasso(alpha=regression_lambda * baseline / (2 * len(y)), tol=1e-14, max_iter=200_000).fit(X, y)
    np.testing.assert_allclose(fit.coef, reference.coef_, atol=1e-6)
    np.testing.assert_allclose(fit.intercept, reference.intercept_, atol=1e-5)
    ones = np.ones(X.shape[1])
    ours = objective(X, y, fit.intercept, fit.coef, regression_lambda, baseline, ones)
    theirs = objective(X, y, reference.intercept_, reference.coef_, regression_lambda, baseline, ones)
    assert ours <= theirs * (1 + 1e-11)  # at least as low as sklearn up to rounding
    assert fit.objective == pytest.approx(ours, rel=1e-10)
    assert fit.sse == pytest.approx(np.sum((y - fit.intercept - X @ fit.coef) ** 2), rel=1e-9)


def test_weighted_penalty_is_a_lasso_on_rescaled_columns():
    X, y = correlated_data(3)
    weights = np.array([0.1, 1.0, 3.0, 0.5, 2.0, 1.0])
    fit = fit_lasso(augmented_gram(X, y), regression_lambda=0.05, baseline_sse=40.0, weights=weights)
    # weight_j |coef_j| = |coef_j * weight_j|: a plain lasso on columns X_j / weight_j.
    plain = fit_lasso(augmented_gram(X / weights, y), regression_lambda=0.05, baseline_sse=40.0)
    np.testing.assert_allclose(fit.coef, plain.coef / weights, atol=1e-8)
    assert fit.objective == pytest.approx(plain.objective, rel=1e-10)


def test_large_penalty_gives_the_mean_and_warm_start_changes_nothing():
    X, y = correlated_data(4)
    fit = fit_lasso(augmented_gram(X, y), regression_lambda=1e6, baseline_sse=1.0)
    assert np.all(fit.coef == 0) and fit.intercept == pytest.approx(y.mean())
    cold = fit_lasso(augmented_gram(X, y), regression_lambda=0.01, baseline_sse=40.0)
    warm = fit_lasso(augmented_gram(X, y), regression_lambda=0.01, baseline_sse=40.0, coef_init=np.full(6, 3.0))
    np.testing.assert_allclose(warm.coef, cold.coef, atol=1e-7)


def test_least_squares_matches_lstsq_also_when_rank_deficient():
    X, y = correlated_data(5, n=200, p=5)
    X = np.column_stack([X, X[:, 0] - 2 * X[:, 1], np.full(len(y), 7.0)])  # a dependent and a constant column
    coef = np.empty(X.shape[1])
    sse = least_squares_gram(augmented_gram(X, y), coef)
    design = np.column_stack([np.ones(len(y)), X])
    solution, *_ = np.linalg.lstsq(design, y, rcond=None)
    best = np.sum((y - design @ solution) ** 2)
    assert sse == pytest.approx(best, rel=1e-8)
    centered = X - X.mean(axis=0)
    np.testing.assert_allclose(centered @ coef, centered @ solution[1:], atol=1e-6)  # same fitted values
    assert coef[-1] == 0.0


def dual_bound(gram, regression_lambda, baseline_sse):
    """lasso_lower_bound in objective units (it bounds SSE + 2 sum t |coef| with t = lambda L / 2)."""
    p = gram.shape[0] - 2
    xx, xy = np.empty((p, p)), np.empty(p)
    yy = centered_gram(gram, xx, xy)
    thresholds = np.full(p, 0.5 * regression_lambda * baseline_sse)
    return lasso_lower_bound(xx, xy, yy, gram[0, 0], thresholds) / baseline_sse


@pytest.mark.parametrize("seed", [6, 7, 8])
def test_lower_bound_lies_between_least_squares_and_lasso_and_is_tight_for_small_penalties(seed):
    X, y = correlated_data(seed)
    X[:, 3] = 1.5  # a constant column does not weaken the bound
    gram = augmented_gram(X, y)
    least_squares = least_squares_gram(gram, np.empty(X.shape[1])) / 40.0
    for regression_lambda in (1e-5, 1e-3, 0.1, 10.0):
        lasso = fit_lasso(gram, regression_lambda=regression_lambda, baseline_sse=40.0).objective
        bound = dual_bound(gram, regression_lambda, 40.0)
        assert least_squares - 1e-12 <= bound <= lasso * (1 + 1e-12)
        if regression_lambda <= 1e-3:  # first-order exact: the gap is far below the penalty's size
            assert lasso - bound <= 1e-3 * (lasso - least_squares)


def test_lower_bound_with_dependent_columns_is_still_a_bound():
    X, y = correlated_data(9, p=4)
    X = np.column_stack([X, X[:, 0] + X[:, 1]])
    gram = augmented_gram(X, y)
    lasso = fit_lasso(gram, regression_lambda=1e-3, baseline_sse=40.0).objective
    assert dual_bound(gram, 1e-3, 40.0) <= lasso * (1 + 1e-12)


def test_bad_gram_is_rejected():
    with pytest.raises(ValueError, match="augmented Gram"):
        fit_lasso(np.zeros((3, 4)), regression_lambda=0.1, baseline_sse=1.0)
