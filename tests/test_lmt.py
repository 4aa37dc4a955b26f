"""LinearModelTreeRegressor against known piecewise-linear truth, np.linalg.lstsq and scikit-learn."""

import json

import numpy as np
import pandas as pd
import pytest
from sklearn.linear_model import LinearRegression
from sklearn.metrics import r2_score
from sklearn.utils.estimator_checks import parametrize_with_checks

from dockxai.trees import LinearModelTreeRegressor, export_text
from dockxai.trees.binning import bin_thresholds
from dockxai.trees.gram import GramLayout, binned_statistics, ridge_penalty, ridge_squared_error
from dockxai.trees.structure import LEAF

GRID = np.linspace(-1.0, 1.0, 41)  # step 0.05: few enough distinct values that every one gets its own bin


def piecewise_linear(n_samples=3000, seed=0):
    """Inputs on a grid and two noiseless outputs, linear on three regions cut at x0 = 0.31 and x1 = -0.19."""
    rng = np.random.default_rng(seed)
    X = rng.choice(GRID, size=(n_samples, 3))
    x0, x1, x2 = X.T
    region_a = x0 <= 0.31
    region_b = ~region_a & (x1 <= -0.19)
    Y = np.select(
        [region_a[:, None], region_b[:, None]],
        [np.column_stack([1 + 2 * x1, -x2]), np.column_stack([0.5 - x2, 3 * x0])],
        np.column_stack([3 * x0 - x1, 2 - x1 + x2]),
    )
    return X, Y


def ridge_lstsq_error(X, Y, slope_penalty):
    """(squared error on the samples, coefficients) of the ridge fit, by np.linalg.lstsq on augmented rows."""
    design = np.column_stack([np.ones(len(X)), X])
    penalty_rows = np.column_stack([np.zeros(X.shape[1]), np.diag(np.sqrt(len(X) * slope_penalty))])
    augmented = np.vstack([design, penalty_rows])
    targets = np.vstack([Y, np.zeros((X.shape[1], Y.shape[1]))])
    coefficients = np.linalg.lstsq(augmented, targets, rcond=None)[0]
    return np.sum((design @ coefficients - Y) ** 2), coefficients


def brute_force_best_split(X, Y, slope_penalty, min_samples_leaf):
    """(objective, feature, lower value, upper value) of the best split, trying every threshold with lstsq."""
    best = (np.inf, None, None, None)
    for feature in range(X.shape[1]):
        values = np.unique(X[:, feature])
        for lower, upper in zip(values[:-1], values[1:]):
            left = X[:, feature] <= lower
            if min(left.sum(), (~left).sum()) < min_samples_leaf:
                continue
            objective = (ridge_lstsq_error(X[left], Y[left], slope_penalty)[0]
                         + ridge_lstsq_error(X[~left], Y[~left], slope_penalty)[0])
            if objective < best[0]:
                best = (objective, feature, lower, upper)
    return best


@parametrize_with_checks([LinearModelTreeRegressor()])
def test_scikit_learn_estimator_checks(estimator, check):
    check(estimator)


def test_recovers_known_piecewise_linear_function_exactly():
    X, Y = piecewise_linear()
    model = LinearModelTreeRegressor(max_leaves=20, min_samples_leaf=5, n_thresholds=None, ridge=1e-8).fit(X, Y)
    X_test, Y_test = piecewise_linear(seed=1)
    assert np.all(r2_score(Y_test, model.predict(X_test), multioutput="raw_values") > 0.9999)
    assert model.tree_.n_leaves == 3
    raw = model.raw_tree()
    internal = raw.feature != LEAF
    splits = sorted(zip(raw.feature[internal], raw.threshold[internal]))
    assert splits[0][0] == 0 and 0.3 < splits[0][1] < 0.35
    assert splits[1][0] == 1 and -0.2 < splits[1][1] < -0.15


def test_random_threshold_search_also_recovers_the_function():
    X, Y = piecewise_linear()
    model = LinearModelTreeRegressor(max_leaves=40, min_samples_leaf=5, n_thresholds=8, ridge=1e-8, random_state=0).fit(X, Y)
    assert np.all(r2_score(Y, model.predict(X), multioutput="raw_values") > 0.9999)


def test_split_scores_equal_lstsq_fits_on_both_sides():
    rng = np.random.default_rng(3)
    X = rng.choice(np.linspace(0, 1, 12), size=(80, 2))
    Y = np.column_stack([np.sin(3 * X[:, 0]) + X[:, 1], X[:, 0] * X[:, 1]])
    slope_penalty = np.array([1e-3, 2e-3])
    layout = GramLayout(2, 2)
    thresholds = [bin_thresholds(X[:, f], 255) for f in range(2)]
    bins = np.column_stack([np.searchsorted(cuts, X[:, f]) for f, cuts in enumerate(thresholds)])
    n_bins = max(map(len, thresholds)) + 1
    left = np.cumsum(binned_statistics(layout.sample_statistics(X, Y), bins, n_bins), axis=1)
    total = left[0, -1]
    checked = 0
    for feature in range(2):
        for bin_id, threshold in enumerate(thresholds[feature]):
            goes_left = X[:, feature] <= threshold
            for statistics, rows in ((left[feature, bin_id], goes_left), (total - left[feature, bin_id], ~goes_left)):
                gram, moments, squares = layout.unpack(statistics)
                score = ridge_squared_error(gram, moments, squares, ridge_penalty(gram[0, 0], slope_penalty))
                expected = ridge_lstsq_error(X[rows], Y[rows], slope_penalty)[0]
                np.testing.assert_allclose(score, expected, rtol=1e-9, atol=1e-10)
                checked += 1
    assert checked == 2 * sum(map(len, thresholds))


def test_root_split_is_the_brute_force_best_split():
    rng = np.random.default_rng(4)
    X = rng.choice(np.linspace(-2, 2, 15), size=(150, 2))
    Y = np.column_stack([np.abs(X[:, 0] - 0.4) + 0.3 * X[:, 1] ** 2, np.tanh(X[:, 1])])
    model = LinearModelTreeRegressor(max_leaves=2, min_samples_leaf=10, n_thresholds=None, standardize=False, ridge=1e-4)
    model.fit(X, Y)
    _, feature, lower, upper = brute_force_best_split(X, Y, 1e-4 * X.var(axis=0), 10)
    assert model.tree_.feature[0] == feature
    assert lower < model.tree_.threshold[0] < upper


def test_best_first_splits_the_leaf_with_the_larger_gain():
    rng = np.random.default_rng(5)
    X = rng.choice(np.linspace(-2, 2, 13), size=(200, 2))
    Y = np.column_stack([np.where(X[:, 0] > 0, np.abs(X[:, 1]), 0.2 * np.abs(X[:, 1] - 1)), X[:, 0] ** 2])
    slope_penalty = 1e-4 * X.var(axis=0)
    model = LinearModelTreeRegressor(max_leaves=3, min_samples_leaf=10, n_thresholds=None, standardize=False, ridge=1e-4)
    tree = model.fit(X, Y).tree_
    root_left = X[:, tree.feature[0]] <= tree.threshold[0]
    gains = []
    for rows in (root_left, ~root_left):
        before = ridge_lstsq_error(X[rows], Y[rows], slope_penalty)[0]
        gains.append(before - brute_force_best_split(X[rows], Y[rows], slope_penalty, 10)[0])
    split_child = tree.children_left[0] if tree.children_left[tree.children_left[0]] != LEAF else tree.children_right[0]
    assert split_child == (tree.children_left[0] if gains[0] > gains[1] else tree.children_right[0])


def test_leaf_models_are_ridge_fits_of_their_samples():
    X, Y = piecewise_linear(seed=2)
    Y = Y + np.random.default_rng(0).normal(scale=0.1, size=Y.shape)
    model = LinearModelTreeRegressor(max_leaves=6, min_samples_leaf=20, random_state=0, ridge=1e-3).fit(X, Y)
    Z = (X - model.input_mean_) / model.input_scale_
    leaves = model.tree_.apply(Z)
    for leaf in np.unique(leaves):
        rows = leaves == leaf
        _, coefficients = ridge_lstsq_error(Z[rows], Y[rows], 1e-3 * Z.var(axis=0))
        np.testing.assert_allclose(model.tree_.intercept[leaf], coefficients[0], atol=1e-9)
        np.testing.assert_allclose(model.tree_.coef[leaf], coefficients[1:].T, atol=1e-9)
    np.testing.assert_array_equal(model.tree_.n_node_samples[np.unique(leaves)], np.bincount(leaves)[np.unique(leaves)])


def test_single_leaf_equals_linear_regression():
    rng = np.random.default_rng(6)
    X = rng.normal(size=(300, 4)) * [1, 10, 100, 0.1]
    y = X @ [1.0, -0.2, 0.03, 5.0] + rng.normal(size=300)
    model = LinearModelTreeRegressor(max_leaves=1, ridge=1e-12).fit(X, y)
    np.testing.assert_allclose(model.predict(X), LinearRegression().fit(X, y).predict(X), rtol=1e-7, atol=1e-7)
    assert model.predict(X).shape == (300,)


def test_growth_limits_are_respected():
    rng = np.random.default_rng(7)
    X = rng.normal(size=(3000, 3))
    Y = np.column_stack([np.sin(2 * X[:, 0]) * X[:, 1], np.cos(X[:, 2])])
    deep = LinearModelTreeRegressor(max_leaves=25, min_samples_leaf=40, random_state=0).fit(X, Y)
    assert deep.tree_.n_leaves == 25
    assert deep.tree_.n_node_samples[deep.tree_.children_left == LEAF].min() >= 40
    shallow = LinearModelTreeRegressor(max_leaves=25, max_depth=3, random_state=0).fit(X, Y)
    assert shallow.tree_.max_depth <= 3 and shallow.tree_.n_leaves <= 8


def test_same_random_state_gives_the_same_tree():
    X, Y = piecewise_linear(seed=3)
    first = LinearModelTreeRegressor(max_leaves=10, min_samples_leaf=5, n_thresholds=3, random_state=11).fit(X, Y)
    second = LinearModelTreeRegressor(max_leaves=10, min_samples_leaf=5, n_thresholds=3, random_state=11).fit(X, Y)
    assert first.tree_.to_dict() == second.tree_.to_dict()


def test_raw_tree_predicts_like_the_model_on_raw_inputs():
    rng = np.random.default_rng(8)
    X = rng.normal(size=(2000, 3)) * [100, 0.01, 3] + [50, 0, -2]
    Y = np.column_stack([np.tanh(X[:, 0] / 100) + X[:, 1] * 50, np.sin(X[:, 2])])
    model = LinearModelTreeRegressor(max_leaves=12, random_state=0).fit(X, Y)
    X_new = rng.normal(size=(500, 3)) * [100, 0.01, 3] + [50, 0, -2]
    np.testing.assert_allclose(model.raw_tree().predict(X_new), model.predict(X_new), rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(model.raw_tree().apply(X), model.tree_.apply((X - model.input_mean_) / model.input_scale_))


def test_payload_round_trip_through_json_gives_identical_predictions():
    X, Y = piecewise_linear(seed=4)
    frame = pd.DataFrame(X, columns=["u", "v", "r"])
    targets = pd.DataFrame(Y, columns=["f1", "f2"])
    model = LinearModelTreeRegressor(max_leaves=5, random_state=0).fit(frame, targets)
    again = LinearModelTreeRegressor.from_payload(json.loads(json.dumps(model.to_payload(), allow_nan=False)))
    np.testing.assert_array_equal(again.predict(frame), model.predict(frame))
    assert list(again.feature_names_in_) == ["u", "v", "r"] and again.output_names_ == ["f1", "f2"]
    assert again.get_params() == model.get_params()
    assert "f1 = " in export_text(again) and "|--- u <= " in export_text(again)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda p: p["params"].update(max_leaves=0), "max_leaves"),
        (lambda p: p["params"].update(unknown=1), "params"),
        (lambda p: p.update(n_features_in=4), "shape \\(4,\\)"),
        (lambda p: p.update(n_outputs=3), "tree reads 3 features into 2 outputs"),
        (lambda p: p.update(input_scale=[1.0, 0.0, 1.0]), "input_scale"),
        (lambda p: p.update(input_mean=[1.0, "a", 1.0]), "input_mean"),
        (lambda p: p.pop("tree"), "missing keys \\['tree'\\]"),
        (lambda p: p["tree"]["children_left"].__setitem__(0, 0), "child ids|parents"),
        (lambda p: p.update(output_names=["f1"]), "output_names"),
    ],
)
def test_from_payload_rejects_malformed_payloads(edit, message):
    X, Y = piecewise_linear(seed=5)
    payload = LinearModelTreeRegressor(max_leaves=3).fit(X, Y).to_payload()
    payload["output_names"] = ["f1", "f2"]
    edit(payload)
    with pytest.raises(ValueError, match=message):
        LinearModelTreeRegressor.from_payload(payload)


@pytest.mark.parametrize(
    ("X", "y", "message"),
    [
        (np.array([[0.0, np.nan], [1.0, 2.0], [2.0, 1.0]]), np.zeros(3), "Input X contains NaN"),
        (np.array([[0.0, np.inf], [1.0, 2.0], [2.0, 1.0]]), np.zeros(3), "Input X contains infinity"),
        (np.ones((3, 2)), np.array([0.0, np.nan, 1.0]), "Input y contains NaN"),
        (np.ones((3, 2)), np.array([[0.0, 1.0], [np.inf, 0.0], [1.0, 1.0]]), "Input y contains infinity"),
        (np.ones((1, 2)), np.zeros(1), "minimum of 2 is required"),
    ],
)
def test_bad_training_data_is_rejected(X, y, message):
    with pytest.raises(ValueError, match=message):
        LinearModelTreeRegressor().fit(X, y)


def test_wrong_feature_count_at_predict_is_rejected():
    X, Y = piecewise_linear(seed=6)
    model = LinearModelTreeRegressor(max_leaves=3).fit(X, Y)
    with pytest.raises(ValueError, match="X has 2 features, but LinearModelTreeRegressor is expecting 3"):
        model.predict(X[:, :2])


@pytest.mark.parametrize(
    ("parameters", "message"),
    [
        ({"max_leaves": 0}, "'max_leaves' parameter of LinearModelTreeRegressor must be an int in the range \\[1, inf\\)"),
        ({"min_samples_leaf": 0.5}, "'min_samples_leaf' parameter .* must be an int"),
        ({"n_thresholds": 0}, "'n_thresholds' parameter .* must be an int in the range \\[1, inf\\) or None"),
        ({"max_bins": 1}, "'max_bins' parameter .* must be an int in the range \\[2, 4096\\]"),
        ({"max_depth": -1}, "'max_depth'"),
        ({"ridge": 0.0}, "'ridge' parameter .* must be a float in the range \\(0.0, inf\\)"),
        ({"ridge": float("nan")}, "'ridge' parameter .* Got nan instead"),
        ({"standardize": "yes"}, "'standardize' parameter .* must be an instance of 'bool'"),
    ],
)
def test_bad_parameters_are_rejected_at_fit(parameters, message):
    X, Y = piecewise_linear(n_samples=50)
    with pytest.raises(ValueError, match=message):
        LinearModelTreeRegressor(**parameters).fit(X, Y)


def test_bin_thresholds_lie_between_neighbouring_values():
    rng = np.random.default_rng(9)
    values = rng.normal(size=5000)
    cuts = bin_thresholds(values, 64)
    assert len(cuts) <= 63 and np.all(np.diff(cuts) > 0)
    sorted_values = np.sort(values)
    positions = np.searchsorted(sorted_values, cuts)
    assert np.all(sorted_values[positions - 1] < cuts) and np.all(cuts < sorted_values[positions])
    counts = np.bincount(np.searchsorted(cuts, values))
    assert counts.max() <= 2 * len(values) / 64
    few = np.array([3.0, 1.0, 3.0, 2.0])
    np.testing.assert_array_equal(bin_thresholds(few, 255), [1.5, 2.5])
