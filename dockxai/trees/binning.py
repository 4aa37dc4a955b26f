"""Candidate thresholds of univariate splits, and the bin (or rank) of every value, for LMT and ORT.

Every threshold lies midway between two neighbouring distinct training values of its feature, so
no training value sits on one, and mapping thresholds to other units cannot move a sample across
one. A sample goes left at threshold k when `x <= thresholds[k]`, i.e. when its index (the number
of thresholds strictly below x, `np.searchsorted(thresholds, x, side="left")`) is at most k.

Bins are quantile bins: at most `max_bins` per feature, their edges a subset of all midpoints.
Ranks are the finest binning: every distinct value its own bin.
"""

from __future__ import annotations

import numpy as np


def bin_thresholds(values: np.ndarray, max_bins: int | None) -> np.ndarray:
    """Sorted thresholds cutting `values` into at most `max_bins` quantile bins (None: one per distinct value)."""
    distinct = np.unique(values)
    if max_bins is not None and distinct.size > max_bins:
        quantiles = np.quantile(values, np.linspace(0, 1, max_bins + 1)[1:-1], method="lower")
        lower = np.unique(quantiles[quantiles < distinct[-1]])
    else:
        lower = distinct[:-1]
    upper = distinct[np.searchsorted(distinct, lower, side="right")]
    return (lower + upper) / 2


def feature_thresholds(X: np.ndarray, max_bins: int | None) -> list[np.ndarray]:
    """Per column of X (n, p), the thresholds of `bin_thresholds`."""
    return [bin_thresholds(column, max_bins) for column in np.asarray(X, dtype=np.float64).T]


def bin_index(X: np.ndarray, thresholds: list[np.ndarray], dtype: type = np.int64) -> np.ndarray:
    """(n, p) index of every value among its feature's thresholds: the number strictly below it."""
    X = np.asarray(X, dtype=np.float64)
    index = np.empty(X.shape, dtype=dtype)
    for feature, cuts in enumerate(thresholds):
        index[:, feature] = np.searchsorted(cuts, X[:, feature], side="left")
    return index
