"""TreeArrays against scikit-learn's own tree arrays and a brute-force walk of the tree."""

import dataclasses
import json

import numpy as np
import pytest
from sklearn.tree import DecisionTreeRegressor

from dockxai.trees.structure import LEAF, TreeArrays, unstandardize_inputs


def sklearn_tree_arrays(n_outputs=2, n_features=3, seed=0):
    """A CART tree from scikit-learn as TreeArrays with random leaf linear models, plus its model and data."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(400, n_features))
    y = np.column_stack([np.sin(X[:, 0] * (k + 1)) + X[:, 1] for k in range(n_outputs)])
    cart = DecisionTreeRegressor(max_leaf_nodes=12, random_state=0).fit(X, y)
    t = cart.tree_
    leaf = t.children_left == -1
    intercept = rng.normal(size=(t.node_count, n_outputs)) * leaf[:, None]
    coef = rng.normal(size=(t.node_count, n_outputs, n_features)) * leaf[:, None, None]
    tree = TreeArrays(
        children_left=t.children_left.astype(np.int64),
        children_right=t.children_right.astype(np.int64),
        feature=np.where(leaf, LEAF, t.feature).astype(np.int64),
        threshold=np.where(leaf, np.nan, t.threshold),
        intercept=intercept,
        coef=coef,
        n_node_samples=t.n_node_samples.astype(np.int64),
    )
    return tree, cart, X


def walk(tree, x):
    """Node ids visited by one sample, walking the tree one node at a time."""
    path = [0]
    while tree.children_left[path[-1]] != LEAF:
        node = path[-1]
        path.append(tree.children_left[node] if x[tree.feature[node]] <= tree.threshold[node] else tree.children_right[node])
    return path


def test_counts_and_depths_match_sklearn():
    tree, cart, _ = sklearn_tree_arrays()
    tree.validate()
    assert tree.n_nodes == cart.tree_.node_count
    assert tree.n_leaves == cart.get_n_leaves()
    assert tree.max_depth == cart.get_depth()
    assert (tree.n_outputs, tree.n_features) == (2, 3)
    expected_depth = [len(walk_to(tree, node)) - 1 for node in range(tree.n_nodes)]
    np.testing.assert_array_equal(tree.node_depth(), expected_depth)


def walk_to(tree, target):
    """Path from the root to `target`, found by searching parents (brute force)."""
    parent = {int(c): p for p in range(tree.n_nodes) for c in (tree.children_left[p], tree.children_right[p]) if c != LEAF}
    path = [target]
    while path[-1] != 0:
        path.append(parent[path[-1]])
    return path


def test_apply_and_decision_path_match_sklearn():
    tree, cart, X = sklearn_tree_arrays()
    X_new = np.random.default_rng(1).normal(size=(300, 3))
    np.testing.assert_array_equal(tree.apply(X_new), cart.apply(X_new))
    np.testing.assert_array_equal(tree.decision_path(X_new).toarray(), cart.decision_path(X_new).toarray())


def test_predict_and_leaf_coefficients_match_brute_force():
    tree, _, _ = sklearn_tree_arrays()
    X_new = np.random.default_rng(2).normal(size=(200, 3))
    expected = []
    for x in X_new:
        leaf = walk(tree, x)[-1]
        expected.append(tree.intercept[leaf] + tree.coef[leaf] @ x)
    np.testing.assert_allclose(tree.predict(X_new), expected, rtol=1e-12, atol=1e-12)
    leaves = [walk(tree, x)[-1] for x in X_new]
    np.testing.assert_array_equal(tree.leaf_coefficients(X_new), tree.coef[leaves])


def test_single_leaf_tree():
    tree = TreeArrays(
        children_left=np.array([LEAF]), children_right=np.array([LEAF]), feature=np.array([LEAF]),
        threshold=np.array([np.nan]), intercept=np.array([[1.5]]), coef=np.array([[[2.0, -1.0]]]),
        n_node_samples=np.array([7]),
    )
    tree.validate()
    X = np.array([[1.0, 1.0], [0.0, 3.0]])
    np.testing.assert_allclose(tree.predict(X), [[2.5], [-1.5]])
    assert tree.max_depth == 0 and tree.n_leaves == 1
    assert tree.predict(np.empty((0, 2))).shape == (0, 1)


def test_wrong_feature_count_is_rejected():
    tree, _, _ = sklearn_tree_arrays()
    with pytest.raises(ValueError, match="expected \\(n_samples, 3\\)"):
        tree.predict(np.zeros((4, 2)))


def test_dict_round_trip_through_json_is_exact():
    tree, _, X = sklearn_tree_arrays()
    document = json.loads(json.dumps(tree.to_dict(), allow_nan=False))
    again = TreeArrays.from_dict(document)
    for field in dataclasses.fields(TreeArrays):
        np.testing.assert_array_equal(getattr(again, field.name), getattr(tree, field.name))
    np.testing.assert_array_equal(again.predict(X), tree.predict(X))


def broken(tree, **changes):
    return dataclasses.replace(tree, **changes)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda t: broken(t, feature=t.feature.astype(np.int32)), "int64"),
        (lambda t: broken(t, threshold=t.threshold[:-1]), "threshold has shape"),
        (lambda t: broken(t, coef=t.coef[:, :1]), "coef has shape"),
        (lambda t: broken(t, children_left=np.where(t.children_left == 1, t.n_nodes + 3, t.children_left)),
         "child ids must lie"),
        (lambda t: broken(t, children_right=np.where(t.children_right == 2, 0, t.children_right)), "child ids"),
        (lambda t: broken(t, children_right=np.where(t.children_right == t.children_right[0], t.children_left[0],
                                                     t.children_right)), "parents"),
        (lambda t: broken(t, threshold=np.where(t.feature != LEAF, np.nan, t.threshold)), "threshold must be NaN"),
        (lambda t: broken(t, feature=np.where(t.feature != LEAF, 3, t.feature)), "feature ids"),
        (lambda t: broken(t, children_right=np.where(t.children_left == LEAF, 5, t.children_right)), "LEAF"),
        (lambda t: broken(t, intercept=np.full_like(t.intercept, np.inf)), "finite"),
    ],
)
def test_malformed_arrays_are_rejected(change, message):
    tree, _, _ = sklearn_tree_arrays()
    with pytest.raises(ValueError, match=message):
        change(tree).validate()


def test_detached_cycle_is_rejected():
    # Root 0 -> (1, 2); nodes 3 and 4 point at each other, each with exactly one parent.
    tree = TreeArrays(
        children_left=np.array([1, LEAF, LEAF, 4, 3]),
        children_right=np.array([2, LEAF, LEAF, 4, 3]),
        feature=np.array([0, LEAF, LEAF, 0, 0]),
        threshold=np.array([0.0, np.nan, np.nan, 0.0, 0.0]),
        intercept=np.zeros((5, 1)), coef=np.zeros((5, 1, 1)), n_node_samples=np.ones(5, dtype=np.int64),
    )
    with pytest.raises(ValueError, match="parents|unreachable"):
        tree.validate()
    orphan_cycle = dataclasses.replace(
        tree, children_left=np.array([1, LEAF, LEAF, 4, LEAF]), children_right=np.array([2, LEAF, LEAF, 3, LEAF]),
        feature=np.array([0, LEAF, LEAF, 0, LEAF]), threshold=np.array([0.0, np.nan, np.nan, 0.0, np.nan]),
    )
    with pytest.raises(ValueError, match="unreachable"):
        orphan_cycle.validate()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.pop("coef"), "missing keys \\['coef'\\]"),
        (lambda d: d.update(extra=1), "unknown keys \\['extra'\\]"),
        (lambda d: d.update(version=99), "version"),
        (lambda d: d["feature"].__setitem__(0, 1.5), "integers only"),
        (lambda d: d["intercept"][0].__setitem__(0, "1.0"), "numbers"),
        (lambda d: d.update(n_features=2), "coef"),
        (lambda d: d["children_left"].__setitem__(0, 0), "child ids|parents"),
    ],
)
def test_from_dict_rejects_malformed_documents(edit, message):
    tree, _, _ = sklearn_tree_arrays()
    document = tree.to_dict()
    edit(document)
    with pytest.raises(ValueError, match=message):
        TreeArrays.from_dict(document)


def test_unstandardize_inputs_gives_same_predictions_on_raw_inputs():
    tree, _, _ = sklearn_tree_arrays(seed=3)
    rng = np.random.default_rng(4)
    mean, scale = rng.normal(size=3) * 5, rng.uniform(0.1, 10, size=3)
    raw = unstandardize_inputs(tree, mean, scale)
    raw.validate()
    X_raw = rng.normal(size=(500, 3)) * scale + mean
    Z = (X_raw - mean) / scale
    np.testing.assert_array_equal(raw.apply(X_raw), tree.apply(Z))
    np.testing.assert_allclose(raw.predict(X_raw), tree.predict(Z), rtol=1e-9, atol=1e-9)
