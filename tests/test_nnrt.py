"""NNRTRegressor against known trees, a per-sample reference, scikit-learn's Ridge and the UCI yacht data."""

import json

import numpy as np
import pandas as pd
import pytest
from sklearn.linear_model import Ridge
from sklearn.metrics import r2_score
from sklearn.utils.estimator_checks import parametrize_with_checks

from dockxai.trees import NNRTRegressor, load_model, save_model
from dockxai.trees.export import checksum

from .conftest import reference_file


def reference_walk(x, weights, offsets, depth):
    """(leaf index, signed distances on the path) of one row, one node at a time."""
    node, path = 0, []
    for _ in range(depth):
        distance = float(weights[node] @ x - offsets[node])
        path.append(distance)
        node = 2 * node + 1 if distance < 0 else 2 * node + 2
    return node - (2**depth - 1), path


def reference_prediction(x, weights, offsets, intercepts, coefs, depth):
    """Eq. 2.33 for one row: the leaf's intercept plus its coefficients times the running hinge products."""
    leaf, path = reference_walk(x, weights, offsets, depth)
    value, product = intercepts[leaf], 1.0
    for i, distance in enumerate(path):
        product *= abs(distance)
        value += coefs[leaf][i] * product
    return leaf, value


def reference_hinge_features(Z, weights, offsets, depth):
    """(leaf of each row, (n, depth) hinge products) of scaled rows Z, row by row."""
    leaves, features = [], []
    for z in Z:
        leaf, path = reference_walk(z, weights, offsets, depth)
        leaves.append(leaf)
        features.append(np.cumprod(np.abs(path)))
    return np.array(leaves), np.array(features)


def known_tree(seed, n_features=4, depth=2):
    """A random NNRT on [0, 1]^n_features: unit hyperplanes through the median of their node's rows."""
    rng = np.random.default_rng(seed)
    n_nodes = 2**depth - 1
    weights = rng.normal(size=(n_nodes, n_features))
    weights /= np.linalg.norm(weights, axis=1, keepdims=True)
    probe = rng.uniform(size=(20000, n_features))
    offsets = np.zeros(n_nodes)
    node = np.zeros(len(probe), dtype=int)
    for level in range(depth):
        for k in range(2**level - 1, 2 ** (level + 1) - 1):
            offsets[k] = np.median(probe[node == k] @ weights[k])
        distance = np.einsum("ij,ij->i", probe, weights[node]) - offsets[node]
        node = np.where(distance < 0, 2 * node + 1, 2 * node + 2)
    intercepts = rng.normal(size=2**depth)
    coefs = 3 * rng.normal(size=(2**depth, depth))
    return weights, offsets, intercepts, coefs, rng


def sample_tree(tree, n_rows, noise=0.05, depth=2):
    weights, offsets, intercepts, coefs, rng = tree
    X = rng.uniform(size=(n_rows, weights.shape[1]))
    signal = np.array([reference_prediction(x, weights, offsets, intercepts, coefs, depth)[1] for x in X])
    return X, signal + noise * signal.std() * rng.normal(size=n_rows)


def random_payload(depth=3, n_features=5, seed=0):
    """A valid payload of a random depth-`depth` tree, as `to_payload` would write it."""
    rng = np.random.default_rng(seed)
    weights = rng.normal(size=(2**depth - 1, n_features))
    weights /= np.linalg.norm(weights, axis=1, keepdims=True)
    return {
        "params": NNRTRegressor(max_depth=depth).get_params(),
        "n_features_in": n_features,
        "feature_names_in": None,
        "n_outputs": 1,
        "output_names": None,
        "input_min": rng.normal(size=n_features).tolist(),
        "input_range": rng.uniform(0.5, 3.0, size=n_features).tolist(),
        "split_weights": weights.tolist(),
        "split_offsets": np.einsum("kj,kj->k", weights, rng.uniform(0.3, 0.7, size=weights.shape)).tolist(),
        "leaf_intercept": rng.normal(size=2**depth).tolist(),
        "leaf_coef": rng.normal(size=(2**depth, depth)).tolist(),
        "loss_curve": {"train": [1.0, 0.5], "validation": [1.1, 0.6]},
        "best_epoch": 1,
        "restart_losses": rng.uniform(size=50).tolist(),
    }


@parametrize_with_checks([NNRTRegressor(n_inits=2, routing_steps=50, max_epochs=5, random_state=0)])
def test_scikit_learn_estimator_checks(estimator, check):
    check(estimator)


def test_known_depth_two_tree_is_recovered_and_needs_the_routing_signal():
    tree = known_tree(seed=1)
    X, y = sample_tree(tree, 3000)
    X_val, y_val = sample_tree(tree, 1000)
    X_test, y_test = sample_tree(tree, 3000)
    settings = dict(max_depth=2, n_inits=10, regression_lambda=1e-6, random_state=0)

    annealed = NNRTRegressor(**settings, routing_steps=400).fit(X, y, X_val, y_val)
    annealed_r2 = r2_score(y_test, annealed.predict(X_test))
    assert annealed_r2 >= 0.97
    root_weights = annealed.raw_splits()[0][0]
    assert abs(root_weights @ tree[0][0]) >= 0.99

    hinge_only = NNRTRegressor(**settings, routing_steps=0, max_epochs=400).fit(X, y, X_val, y_val)
    hinge_r2 = r2_score(y_test, hinge_only.predict(X_test))
    assert hinge_r2 < annealed_r2 - 0.05
    assert 1 - hinge_r2 > 3 * (1 - annealed_r2)


def test_target_linear_along_one_direction_is_fit_at_depth_one():
    rng = np.random.default_rng(2)
    scales = np.array([1.0, 10.0, 0.1, 5.0, 1.0])
    X, X_test = (rng.uniform(-2, 3, size=(n, 5)) * scales for n in (2000, 1000))
    direction = rng.normal(size=5)
    model = NNRTRegressor(max_depth=1, n_inits=5, regression_lambda=1e-8, random_state=0).fit(X, X @ direction)
    assert r2_score(X_test @ direction, model.predict(X_test)) > 0.999


def test_leaf_coefficients_are_ridge_on_each_leafs_rows():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(600, 3)) * [1.0, 5.0, 0.2]
    y = np.sin(X[:, 0]) + 0.2 * X[:, 1] * (X[:, 2] > 0) + 0.1 * rng.normal(size=600)
    regression_lambda = 1e-3
    model = NNRTRegressor(max_depth=2, n_inits=3, routing_steps=30, max_epochs=3,
                          regression_lambda=regression_lambda, random_state=0).fit(X, y, X[:100], y[:100])
    Z = (X - X.min(axis=0)) / (X.max(axis=0) - X.min(axis=0))
    leaves, features = reference_hinge_features(Z, model.split_weights_, model.split_offsets_, 2)
    np.testing.assert_array_equal(leaves, model.apply(X))
    checked = 0
    for leaf in range(4):
        rows = leaves == leaf
        if rows.sum() < 3:
            continue
        ridge = Ridge(alpha=regression_lambda * len(X)).fit(features[rows], y[rows])
        np.testing.assert_allclose(model.leaf_coef_[leaf], ridge.coef_, rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(model.leaf_intercept_[leaf], ridge.intercept_, rtol=1e-6, atol=1e-8)
        checked += 1
    assert checked >= 2


def test_vectorized_routing_and_prediction_match_a_per_sample_reference():
    payload = random_payload(depth=3, n_features=5)
    model = NNRTRegressor.from_payload(payload)
    rng = np.random.default_rng(4)
    X = np.asarray(payload["input_min"]) + rng.uniform(-0.2, 1.2, size=(100, 5)) * np.asarray(payload["input_range"])
    Z = (X - np.asarray(payload["input_min"])) / np.asarray(payload["input_range"])
    weights, offsets = np.asarray(payload["split_weights"]), np.asarray(payload["split_offsets"])
    intercepts, coefs = payload["leaf_intercept"], payload["leaf_coef"]
    expected = [reference_prediction(z, weights, offsets, intercepts, coefs, 3) for z in Z]
    leaves = np.array([leaf for leaf, _ in expected])
    assert len(np.unique(leaves)) >= 6
    np.testing.assert_array_equal(model.apply(X), leaves)
    np.testing.assert_allclose(model.predict(X), [value for _, value in expected], rtol=1e-12, atol=1e-12)
    raw_weights, raw_offsets = model.raw_splits()
    np.testing.assert_array_equal(leaves, [reference_walk(x, raw_weights, raw_offsets, 3)[0] for x in X])


def test_soft_routing_becomes_the_hard_tree_as_the_temperature_falls():
    import torch

    from dockxai.trees.nnrt import _Data, _hard_objective, _initial_splits, _soft_loss

    rng = np.random.default_rng(8)
    X = rng.uniform(size=(500, 3))
    y = np.sin(4 * X[:, 0]) + X[:, 1] * X[:, 2]
    train = _Data.of(X, y)
    weights, offsets = _initial_splits(train.inputs, 3, 4, rng)
    offsets += 1e-9  # initial thresholds sit on a row's projection; soft routing splits such a row in halves
    hard = _hard_objective(train, weights, offsets, 3, alpha=0.0)
    cold = _soft_loss(train.inputs, train.target, weights, offsets, 3, temperature=1e-12, alpha=0.0)
    warm = _soft_loss(train.inputs, train.target, weights, offsets, 3, temperature=0.2, alpha=0.0)
    np.testing.assert_allclose(cold.numpy(), hard.numpy(), rtol=1e-8)
    assert not torch.allclose(warm, hard, rtol=1e-3)


def test_predictions_do_not_depend_on_the_column_order():
    rng = np.random.default_rng(5)
    X, X_test = (rng.uniform(-2, 3, size=(n, 5)) * [1, 10, 0.1, 5, 1] for n in (1500, 500))
    y = np.sin(X[:, 0]) + 0.1 * X[:, 1] * (X[:, 3] > 0)
    order = np.array([3, 0, 4, 1, 2])
    settings = dict(max_depth=2, n_inits=3, routing_steps=100, random_state=7)
    original = NNRTRegressor(**settings).fit(X, y).predict(X_test)
    permuted = NNRTRegressor(**settings).fit(X[:, order], y).predict(X_test[:, order])
    np.testing.assert_allclose(permuted, original, rtol=1e-12, atol=1e-12)


def test_uci_yacht_depth_and_lambda_chosen_on_validation():
    data = np.loadtxt(reference_file("yacht_hydrodynamics.data"), skiprows=2)
    assert data.shape == (308, 7)
    X, y = data[:, :6], data[:, 6]
    order = np.random.default_rng(0).permutation(len(y))
    train, validation, test = order[:200], order[200:250], order[250:]
    candidates = [
        NNRTRegressor(max_depth=depth, regression_lambda=value, n_inits=10, random_state=0)
        .fit(X[train], y[train], X[validation], y[validation])
        for depth in (1, 2, 3) for value in (1e-6, 1e-4, 1e-3)
    ]
    best = max(candidates, key=lambda model: model.score(X[validation], y[validation]))
    assert r2_score(y[test], best.predict(X[test])) >= 0.99


def test_loss_curve_records_every_epoch_and_the_kept_epoch_is_the_best_on_validation():
    tree = known_tree(seed=2)
    X, y = sample_tree(tree, 800)
    X_val, y_val = sample_tree(tree, 300)
    model = NNRTRegressor(max_depth=2, n_inits=2, routing_steps=0, max_epochs=40, n_iter_no_change=40, tol=0.0,
                          random_state=0).fit(X, y, X_val, y_val)
    curve = model.loss_curve_
    assert len(curve["train"]) == len(curve["validation"]) == model.n_iter_ + 1 == 41
    assert model.best_epoch_ == int(np.argmin(curve["validation"]))
    np.testing.assert_allclose(np.mean((model.predict(X_val) - y_val) ** 2), min(curve["validation"]), rtol=1e-9)
    assert min(curve["train"]) < curve["train"][0]


def test_early_stopping_ends_after_n_iter_no_change_epochs_without_gain():
    tree = known_tree(seed=3)
    X, y = sample_tree(tree, 800)
    X_val, y_val = sample_tree(tree, 300)
    model = NNRTRegressor(max_depth=2, n_inits=2, routing_steps=100, max_epochs=500, n_iter_no_change=5,
                          random_state=0).fit(X, y, X_val, y_val)
    validation = np.array(model.loss_curve_["validation"])
    assert model.n_iter_ < 500
    assert model.n_iter_ == model.best_epoch_ + 5
    assert np.all(validation[model.best_epoch_ + 1:] >= validation[model.best_epoch_] - model.tol)


def test_saved_model_loads_without_pickle_and_predicts_the_same(tmp_path):
    rng = np.random.default_rng(6)
    X = pd.DataFrame(rng.normal(size=(400, 3)), columns=["u", "v", "r"])
    y = pd.Series(np.tanh(X["u"] - X["v"]) + 0.3 * X["r"] ** 2, name="f3")
    model = NNRTRegressor(max_depth=2, n_inits=2, routing_steps=30, random_state=0).fit(X, y)
    path = save_model(model, tmp_path / "nnrt.json", provenance={"stage": "test"})
    loaded = load_model(path)
    assert isinstance(loaded, NNRTRegressor) and loaded.get_params() == model.get_params()
    assert list(loaded.feature_names_in_) == ["u", "v", "r"] and loaded.output_names_ == ["f3"]
    np.testing.assert_array_equal(loaded.predict(X), model.predict(X))
    assert loaded.loss_curve_ == model.loss_curve_ and loaded.best_epoch_ == model.best_epoch_
    np.testing.assert_array_equal(loaded.restart_losses_, model.restart_losses_)

    document = json.loads(path.read_text())
    document["payload"]["split_weights"][0][0] += 0.5
    document["checksum"] = checksum("nnrt", document["payload"])
    path.write_text(json.dumps(document))
    with pytest.raises(ValueError, match="unit vectors"):
        load_model(path)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda p: p.update(leaf_coef=p["leaf_coef"][:-1]), "leaf_coef"),
        (lambda p: p.update(n_outputs=2), "n_outputs"),
        (lambda p: p.update(input_range=[0.0] * 5), "input_range"),
        (lambda p: p["params"].update(max_depth=2), "split_weights"),
        (lambda p: p.update(loss_curve={"train": [1.0]}), "loss_curve"),
        (lambda p: p.update(best_epoch=2), "best_epoch"),
        (lambda p: p.update(restart_losses=[0.1]), "restart_losses"),
        (lambda p: p.update(extra=1), "unknown keys"),
    ],
)
def test_malformed_payloads_are_rejected(change, message):
    payload = random_payload()
    change(payload)
    with pytest.raises(ValueError, match=message):
        NNRTRegressor.from_payload(payload)


@pytest.mark.parametrize(
    ("parameters", "message"),
    [
        ({"max_depth": 0}, "max_depth"),
        ({"max_depth": 9}, "max_depth"),
        ({"n_inits": 0}, "n_inits"),
        ({"learning_rate": 0.0}, "learning_rate"),
        ({"regression_lambda": -1.0}, "regression_lambda"),
        ({"batch_size": 1}, "batch_size"),
        ({"validation_fraction": 1.5}, "validation_fraction"),
    ],
)
def test_bad_parameters_raise_one_clear_value_error(parameters, message):
    X = np.random.default_rng(0).normal(size=(50, 2))
    with pytest.raises(ValueError, match=message):
        NNRTRegressor(**parameters).fit(X, X[:, 0])


def test_bad_data_raises_value_error():
    X = np.random.default_rng(0).normal(size=(50, 2))
    with pytest.raises(ValueError, match="X_val and y_val"):
        NNRTRegressor(n_inits=1).fit(X, X[:, 0], X_val=X)
    with pytest.raises(ValueError, match="y_val"):
        NNRTRegressor(n_inits=1).fit(X, X[:, 0], X, X[:10, 0])
    with pytest.raises(ValueError, match="NaN"):
        NNRTRegressor(n_inits=1).fit(np.where(X > 2, np.nan, X), X[:, 0])
