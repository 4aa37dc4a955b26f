"""Lasso and least squares for one tree leaf, solved from the leaf's Gram statistics.

A leaf holding rows X (n, p) and targets y is summarized by the augmented Gram matrix
`A = Z.T @ Z` of `Z = [1, X, y]` (shape (p + 2, p + 2)): it carries n, the column sums, X^T X,
X^T y and y^T y, and it adds up over disjoint sets of rows, which is what lets a tree score every
threshold from cumulative sums. The leaf model `y ~ intercept + X @ coef` minimizes

    SSE(intercept, coef) / baseline_sse + regression_lambda * sum_j weight_j * |coef_j|

with the intercept unpenalized (weights default to 1). It is solved exactly from the optimality
conditions when the signs of a warm start are right, else by coordinate descent finished the
same way; `lasso_lower_bound` is a cheap certified lower bound of the minimum, for screening.
The kernels are compiled with numba so that the tree search can call them in its own loops.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

MAX_SWEEPS = 10_000
"""Coordinate descent stops after this many sweeps even if not converged (it converges far sooner)."""

RELATIVE_TOLERANCE = 1e-15
"""Stop when a sweep lowers SSE + penalty by less than this times the leaf's centered y^T y."""

CONSTANT_VARIANCE = 1e-12
"""A column whose centered sum of squares is below this times n is constant in the leaf: coef 0."""


@dataclass(frozen=True)
class LassoFit:
    """A fitted leaf model and its share of the tree objective."""

    intercept: float
    coef: np.ndarray  # (p,)
    sse: float  # sum of squared residuals (target units squared)
    objective: float  # sse / baseline_sse + regression_lambda * sum_j weight_j |coef_j|


def augmented_gram(X: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(p + 2, p + 2) Gram matrix of [1, X, y] for rows X (n, p) and targets y (n,)."""
    Z = np.column_stack([np.ones(X.shape[0]), np.asarray(X, dtype=np.float64), np.asarray(y, dtype=np.float64)])
    return Z.T @ Z


def fit_lasso(
    gram: np.ndarray,
    *,
    regression_lambda: float,
    baseline_sse: float,
    weights: np.ndarray | None = None,
    coef_init: np.ndarray | None = None,
) -> LassoFit:
    """Lasso leaf model from an augmented Gram matrix (see `augmented_gram`).

    `weights` (p,) scale each coefficient's penalty; `coef_init` warm-starts the descent.
    """
    gram = np.ascontiguousarray(gram, dtype=np.float64)
    n_features = gram.shape[0] - 2
    if gram.shape != (n_features + 2, n_features + 2) or n_features < 1 or gram[0, 0] <= 0:
        raise ValueError(f"gram must be a (p + 2, p + 2) augmented Gram matrix of at least one row, "
                         f"got shape {gram.shape}")
    if baseline_sse <= 0 or regression_lambda < 0:
        raise ValueError("baseline_sse must be > 0 and regression_lambda >= 0")
    weights = np.ones(n_features) if weights is None else np.asarray(weights, dtype=np.float64)
    coef = np.zeros(n_features) if coef_init is None else np.array(coef_init, dtype=np.float64)
    thresholds = 0.5 * regression_lambda * baseline_sse * weights
    intercept, sse = lasso_gram(gram, thresholds, coef)
    objective = sse / baseline_sse + regression_lambda * float(np.abs(coef) @ weights)
    return LassoFit(intercept=intercept, coef=coef, sse=sse, objective=objective)


@njit(cache=True)
def centered_gram(gram: np.ndarray, xx: np.ndarray, xy: np.ndarray) -> float:
    """Fill xx (p, p) and xy (p,) with X^T X and X^T y of the leaf's rows after subtracting the
    column means; returns the centered y^T y."""
    p = gram.shape[0] - 2
    n = gram[0, 0]
    for j in range(p):
        for k in range(p):
            xx[j, k] = gram[1 + j, 1 + k] - gram[0, 1 + j] * gram[0, 1 + k] / n
        xy[j] = gram[1 + j, p + 1] - gram[0, 1 + j] * gram[0, p + 1] / n
    return max(gram[p + 1, p + 1] - gram[0, p + 1] ** 2 / n, 0.0)


@njit(cache=True)
def lasso_gram(gram: np.ndarray, thresholds: np.ndarray, coef: np.ndarray) -> tuple[float, float]:
    """Minimize SSE + 2 * sum_j thresholds_j |coef_j| over the leaf's linear models, in place on coef.

    `coef` holds the warm start on entry and the solution on exit. Returns (intercept, SSE).
    Columns that are constant in the leaf get coefficient 0. The optimality conditions are first
    solved exactly for the nonzero pattern and signs of the warm start (enough when it is close,
    as a least-squares fit is for small penalties); only if that fails does descent run, and as
    it converges slowly when columns are correlated, its answer is finished the same way.
    """
    p = gram.shape[0] - 2
    n = gram[0, 0]
    xx, xy = np.empty((p, p)), np.empty(p)
    yy = centered_gram(gram, xx, xy)
    active = np.empty(p, dtype=np.bool_)
    for j in range(p):
        active[j] = xx[j, j] > CONSTANT_VARIANCE * n
        if not active[j]:
            coef[j] = 0.0
    if not _polish(xx, xy, thresholds, coef):
        _descend(xx, xy, yy, thresholds, active, coef)
        _polish(xx, xy, thresholds, coef)
    fitted = xx @ coef
    sse = yy - 2.0 * (coef @ xy) + coef @ fitted
    intercept = (gram[0, p + 1] - coef @ gram[0, 1 : p + 1]) / n
    return intercept, max(sse, 0.0)


@njit(cache=True)
def _descend(xx: np.ndarray, xy: np.ndarray, yy: float, thresholds: np.ndarray, active: np.ndarray,
             coef: np.ndarray) -> None:
    """Cyclic coordinate descent on the active columns, in place on coef."""
    p = xy.size
    fitted = xx @ coef  # X^T X coef, kept current as coef changes
    tolerance = RELATIVE_TOLERANCE * max(yy, 1e-300)
    for _ in range(MAX_SWEEPS):
        decrease = 0.0
        for j in range(p):
            if not active[j]:
                continue
            partial = xy[j] - fitted[j] + xx[j, j] * coef[j]
            if partial > thresholds[j]:
                updated = (partial - thresholds[j]) / xx[j, j]
            elif partial < -thresholds[j]:
                updated = (partial + thresholds[j]) / xx[j, j]
            else:
                updated = 0.0
            step = updated - coef[j]
            if step != 0.0:
                coef[j] = updated
                for k in range(p):
                    fitted[k] += xx[k, j] * step
                decrease += xx[j, j] * step * step
        if decrease <= tolerance:
            return


@njit(cache=True)
def _polish(xx: np.ndarray, xy: np.ndarray, thresholds: np.ndarray, coef: np.ndarray) -> bool:
    """Replace coef by the exact lasso solution with the same nonzero pattern and signs, if one
    exists and satisfies the optimality conditions: X_A^T X_A c = X_A^T y - t_A sign(c) on the
    nonzero set A, and |X_j^T (y - X c)| <= t_j elsewhere. True if it did."""
    support = np.flatnonzero(coef)
    system = np.empty((support.size, support.size))
    solution = np.empty(support.size)
    for a in range(support.size):
        j = support[a]
        solution[a] = xy[j] - thresholds[j] * np.sign(coef[j])
        for b in range(support.size):
            system[a, b] = xx[j, support[b]]
    if not _cholesky_solve(system, solution):
        return False
    candidate = np.zeros(coef.size)
    for a in range(support.size):
        if np.sign(solution[a]) != np.sign(coef[support[a]]):
            return False
        candidate[support[a]] = solution[a]
    gradient = xy - xx @ candidate
    for j in range(coef.size):
        if candidate[j] == 0.0 and abs(gradient[j]) > thresholds[j] * (1 + 1e-9) + 1e-12 * abs(xy[j]):
            return False
    coef[:] = candidate
    return True


@njit(cache=True)
def _cholesky_solve(system: np.ndarray, rhs: np.ndarray) -> bool:
    """Solve a symmetric positive definite system in place (rhs becomes the solution); False,
    leaving garbage, if it is not numerically positive definite."""
    k = rhs.size
    for j in range(k):
        pivot = system[j, j]
        for m in range(j):
            pivot -= system[j, m] ** 2
        if pivot <= 1e-12 * system[j, j] or pivot <= 0.0:
            return False
        system[j, j] = np.sqrt(pivot)
        for i in range(j + 1, k):
            value = system[i, j]
            for m in range(j):
                value -= system[i, m] * system[j, m]
            system[i, j] = value / system[j, j]
    for i in range(k):
        value = rhs[i]
        for m in range(i):
            value -= system[i, m] * rhs[m]
        rhs[i] = value / system[i, i]
    for i in range(k - 1, -1, -1):
        value = rhs[i]
        for m in range(i + 1, k):
            value -= system[m, i] * rhs[m]
        rhs[i] = value / system[i, i]
    return True


@njit(cache=True)
def lasso_lower_bound(xx: np.ndarray, xy: np.ndarray, yy: float, n: float, thresholds: np.ndarray) -> float:
    """A lower bound of min SSE + 2 * sum_j thresholds_j |coef_j| (the lasso of `lasso_gram`),
    from the centered statistics of n rows (lower triangle of xx read; xx, xy overwritten).

    By lasso duality, any u with |X_j^T u| <= thresholds_j for all j bounds the minimum below by
    ||y||^2 - ||y - u||^2. From the least-squares fit b (residual r) take u = r + X G^-1 (c g),
    g = thresholds * sign(b), 0 <= c <= 1: the bound is SSE(b) + 2 c A - c^2 B with
    A = sum_j thresholds_j |b_j| and B = g^T G^-1 g, best at c = min(1, A / B). It agrees with
    the lasso minimum to first order in the thresholds, unlike SSE(b) alone. Dependent columns
    would break the construction; then SSE(b) is returned.
    """
    sse, dependent = _factor(xx, xy, yy, n)
    p = xy.size
    if dependent:
        return sse
    coef, direction = np.zeros(p), np.zeros(p)
    weight = 0.0  # A
    for j in range(p - 1, -1, -1):
        if xx[j, j] == 0.0:
            continue  # a constant column: X_j = 0, so its constraint holds for any u
        value = xy[j]
        for i in range(j + 1, p):
            value -= xx[i, j] * coef[i]
        coef[j] = value / xx[j, j]
        weight += thresholds[j] * abs(coef[j])
    curvature = 0.0  # B = ||factor^-1 g||^2
    for j in range(p):
        if xx[j, j] == 0.0:
            continue
        value = thresholds[j] * np.sign(coef[j])
        for k in range(j):
            value -= xx[j, k] * direction[k]
        direction[j] = value / xx[j, j]
        curvature += direction[j] ** 2
    if weight == 0.0:
        return sse
    if weight >= curvature:
        return sse + 2.0 * weight - curvature
    return sse + weight * weight / curvature


@njit(cache=True)
def _factor(xx: np.ndarray, xy: np.ndarray, yy: float, n: float) -> tuple[float, int]:
    """(least-squares SSE, number of dependent columns) from centered statistics of n rows.

    A Cholesky factorization of X^T X (lower triangle read) that skips constant columns and
    columns dependent on earlier ones, so rank-deficient leaves still give the exact minimum. On
    exit the lower triangle of xx holds the factor (zero columns where skipped) and xy the
    factor's inverse applied to X^T y.
    """
    p = xy.size
    sse = yy
    dependent = 0
    for j in range(p):
        diagonal = xx[j, j]
        pivot = diagonal
        for k in range(j):
            pivot -= xx[j, k] ** 2
        constant = diagonal <= CONSTANT_VARIANCE * n
        if constant or pivot <= 1e-10 * diagonal:
            dependent += not constant
            for i in range(j, p):
                xx[i, j] = 0.0
            xy[j] = 0.0
            continue
        root = np.sqrt(pivot)
        xx[j, j] = root
        for i in range(j + 1, p):
            value = xx[i, j]
            for k in range(j):
                value -= xx[i, k] * xx[j, k]
            xx[i, j] = value / root
        value = xy[j]
        for k in range(j):
            value -= xx[j, k] * xy[k]
        xy[j] = value / root
        sse -= xy[j] ** 2
    return max(sse, 0.0), dependent


@njit(cache=True)
def least_squares_gram(gram: np.ndarray, coef: np.ndarray) -> float:
    """Least-squares coefficients of the leaf into coef (0 for constant or dependent columns);
    returns their SSE, the smallest of any linear model of the leaf."""
    p = gram.shape[0] - 2
    factor, projected = np.empty((p, p)), np.empty(p)
    sse = _factor(factor, projected, centered_gram(gram, factor, projected), gram[0, 0])[0]
    for j in range(p - 1, -1, -1):
        if factor[j, j] == 0.0:
            coef[j] = 0.0
            continue
        value = projected[j]
        for i in range(j + 1, p):
            value -= factor[i, j] * coef[i]
        coef[j] = value / factor[j, j]
    return sse
