"""Numbers that judge an imitation: regression errors and rates with confidence intervals."""

from __future__ import annotations

import math

import numpy as np
from scipy.stats import norm
from sklearn.metrics import mean_absolute_error, mean_squared_error, r2_score


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial rate; (nan, nan) for no trials. Its bound at a rate of 0
    (or 1) is exactly 0 (or 1), where the formula leaves a rounding error."""
    if trials <= 0:
        return (math.nan, math.nan)
    z = norm.ppf(0.5 + confidence / 2)
    rate = successes / trials
    centre = (rate + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z * math.sqrt(rate * (1 - rate) / trials + z * z / (4 * trials * trials)) / (1 + z * z / trials)
    low = 0.0 if successes <= 0 else max(0.0, centre - half)
    high = 1.0 if successes >= trials else min(1.0, centre + half)
    return (low, high)


def independent_difference_interval(successes1: int, trials1: int, successes2: int, trials2: int,
                                    confidence: float = 0.95) -> tuple[float, float, float]:
    """(difference, low, high) of rate 1 - rate 2 from two independent samples (no pairing of
    episodes): Newcombe's hybrid score interval (Statistics in Medicine 17:873, 1998, method 10),
    the two Wilson intervals combined; (nan, nan, nan) when a sample is empty."""
    if trials1 <= 0 or trials2 <= 0:
        return (math.nan, math.nan, math.nan)
    return newcombe_interval(successes1 / trials1, wilson_interval(successes1, trials1, confidence),
                             successes2 / trials2, wilson_interval(successes2, trials2, confidence))


def newcombe_interval(p1: float | np.ndarray, interval1: tuple, p2: float | np.ndarray, interval2: tuple,
                      phi: float | np.ndarray = 0.0) -> tuple:
    """(p1 - p2, low, high): Newcombe's method 10, the two rates' Wilson intervals (low, high)
    combined, with the correlation `phi` of paired outcomes (0 for independent samples). Floats,
    or numpy arrays of many tables at once (elementwise)."""
    (l1, u1), (l2, u2) = interval1, interval2
    delta = np.sqrt(np.maximum((p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2, 0.0))
    epsilon = np.sqrt(np.maximum((u1 - p1) ** 2 - 2 * phi * (u1 - p1) * (p2 - l2) + (p2 - l2) ** 2, 0.0))
    difference = p1 - p2
    return (difference, difference - delta, difference + epsilon)


def regression_scores(y_true: np.ndarray, y_predicted: np.ndarray) -> dict[str, float]:
    """MAE, MSE and R^2 by scikit-learn. Several outputs (columns) are pooled: MAE and MSE over
    every entry, R^2 as 1 - total squared error / total variance (`variance_weighted`)."""
    return {
        "mae": float(mean_absolute_error(y_true, y_predicted)),
        "mse": float(mean_squared_error(y_true, y_predicted)),
        "r2": float(r2_score(y_true, y_predicted, multioutput="variance_weighted")),
    }


def rate_summary(flags: np.ndarray) -> dict[str, float]:
    """Rate of True in `flags` with its 95 % Wilson interval."""
    flags = np.asarray(flags, dtype=bool)
    low, high = wilson_interval(int(flags.sum()), len(flags))
    return {"rate": float(flags.mean()) if len(flags) else math.nan, "low": low, "high": high}
