"""Exact interventional Shapley values by enumerating every coalition of features.

For a model f, a state x and background rows b (e.g. training states), the value of a coalition S
of features is `v(S) = mean over b of f(x_S, b_notS)`: the prediction with the features in S set
to the state's values and the others to each background row's. Feature j's Shapley value is

    phi_j = sum over S not holding j of |S|! (d - |S| - 1)! / d! * (v(S + j) - v(S)),

so that `sum_j phi_j = v(all) - v(none) = f(x) - mean_b f(b)` (efficiency), a feature the model
never reads gets 0 (dummy), and features the model and background treat alike get equal values
(symmetry). With d = 9 states there are 512 coalitions: all 512 x n_background hybrid rows go
through one batched predict; the values are then weighted sums of the 512 coalition values.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

MAX_FEATURES = 16
"""Most features enumerated exactly (2^16 coalitions); beyond, the cost doubles per feature."""

DEFAULT_MAX_ROWS = 2**20
"""Most hybrid rows per predict call: 512 coalitions x 2048 background rows."""


def coalition_masks(n_features: int) -> np.ndarray:
    """(2^d, d) bool: row s holds the features in coalition s (bit j of s set: feature j in S).

    Row 0 is the empty coalition, the last row every feature.
    """
    if not 1 <= n_features <= MAX_FEATURES:
        raise ValueError(f"exact Shapley values enumerate 2^d coalitions; d must lie in [1, {MAX_FEATURES}], "
                         f"got {n_features}")
    codes = np.arange(2**n_features)
    return ((codes[:, None] >> np.arange(n_features)) & 1).astype(bool)


def shapley_from_coalition_values(coalition_values: np.ndarray) -> np.ndarray:
    """(d, n_outputs) Shapley values from v (2^d, n_outputs), ordered as `coalition_masks`.

    Each value is a weighted sum of the differences v(S + j) - v(S), taken before weighting so
    that a feature the model never reads gets exactly 0 (its differences are all exactly 0).
    """
    coalition_values = np.asarray(coalition_values, dtype=np.float64).reshape(coalition_values.shape[0], -1)
    n_features = coalition_values.shape[0].bit_length() - 1
    if coalition_values.shape[0] != 2**n_features or n_features < 1:
        raise ValueError(f"need 2^d coalition values, got {coalition_values.shape[0]}")
    codes = np.arange(2**n_features)
    size = np.array([int(code).bit_count() for code in codes])
    weight = np.array([math.factorial(k) * math.factorial(n_features - k - 1) / math.factorial(n_features)
                       for k in range(n_features)])
    values = np.empty((n_features, coalition_values.shape[1]))
    for j in range(n_features):
        without = codes[(codes >> j) & 1 == 0]
        differences = coalition_values[without | (1 << j)] - coalition_values[without]
        values[j] = weight[size[without]] @ differences
    return values


@dataclass(frozen=True)
class ShapleyValues:
    """Shapley values of every output: `values` (n_outputs, d), `base_value` (n_outputs,) the mean
    prediction over the background, `prediction` (n_outputs,) f at the state."""

    values: np.ndarray
    base_value: np.ndarray
    prediction: np.ndarray
    n_background: int


def exact_shapley(
    predict: Callable[[np.ndarray], np.ndarray],
    state: np.ndarray,
    background: np.ndarray,
    *,
    max_rows: int = DEFAULT_MAX_ROWS,
) -> ShapleyValues:
    """Exact interventional Shapley values of `predict` at `state` (d,) against `background` (n, d).

    `predict` maps rows (m, d) to (m,) or (m, n_outputs). The rows go through it in one call
    when 2^d * n <= `max_rows`, else in blocks of coalitions.
    """
    state = np.asarray(state, dtype=np.float64)
    background = np.asarray(background, dtype=np.float64)
    if state.ndim != 1:
        raise ValueError(f"state must be one row (d,), got shape {state.shape}")
    if background.ndim != 2 or background.shape[1] != state.shape[0] or background.shape[0] == 0:
        raise ValueError(f"background must be (n >= 1, {state.shape[0]}) rows, got shape {background.shape}")
    if not (np.all(np.isfinite(state)) and np.all(np.isfinite(background))):
        raise ValueError("state and background must be finite")
    masks = coalition_masks(state.shape[0])
    n_background = background.shape[0]
    per_block = max(1, max_rows // n_background)
    blocks = []
    for start in range(0, masks.shape[0], per_block):
        block = masks[start : start + per_block]
        rows = np.where(block[:, None, :], state, background[None, :, :]).reshape(-1, state.shape[0])
        predicted = np.asarray(predict(rows), dtype=np.float64).reshape(block.shape[0], n_background, -1)
        blocks.append(predicted.mean(axis=1))
    coalition_values = np.concatenate(blocks)  # (2^d, n_outputs)
    values = shapley_from_coalition_values(coalition_values).T
    return ShapleyValues(values=values, base_value=coalition_values[0], prediction=coalition_values[-1],
                         n_background=n_background)


def background_sample(states: np.ndarray, n: int = 100, *, seed: int = 0) -> np.ndarray:
    """`n` rows of `states` drawn without replacement with `seed` (all rows if there are fewer),
    in their original order: the background of `exact_shapley`."""
    states = np.asarray(states, dtype=np.float64)
    if states.ndim != 2 or states.shape[0] == 0:
        raise ValueError(f"background states must be a non-empty (n, d) array, got shape {states.shape}")
    if n < 1:
        raise ValueError(f"background size must be at least 1, got {n}")
    if states.shape[0] <= n:
        return states.copy()
    rows = np.sort(np.random.default_rng(seed).choice(states.shape[0], size=n, replace=False))
    return states[rows]
