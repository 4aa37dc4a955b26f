"""The tree package as a library: importable alone, one registry of model kinds, compiled routing."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dockxai.trees import (
    MODEL_KINDS,
    LinearModelTreeRegressor,
    OptimalTreeRegressor,
    TreeArrays,
    load_model,
    model_class,
    register_kind,
    save_model,
)
from dockxai.trees.kinds import ModelKind
from dockxai.trees.structure import LEAF

ROOT = Path(__file__).resolve().parents[1]
PIPELINE = ("dockxai.dataset", "dockxai.storage", "dockxai.stages", "dockxai.evaluation")

ISOLATION_SCRIPT = """
import json, sys, tempfile
import numpy as np
import dockxai.trees
from dockxai.trees import LinearModelTreeRegressor, NNRTRegressor, OptimalTreeRegressor, load_model, save_model
from dockxai.trees.ort import OptimalTreeRegressor as Ort
X = np.random.default_rng(0).normal(size=(200, 3)); y = X[:, 0] * (X[:, 1] > 0)
with tempfile.TemporaryDirectory() as folder:
    for model in (LinearModelTreeRegressor(max_leaves=3), Ort(max_depth=1, n_restarts=1, cp=0.0)):
        load_model(save_model(model.fit(X, y), folder + "/m.json", provenance={}))
print(json.dumps(sorted(sys.modules)))
"""


def test_trees_import_and_run_without_the_pipeline():
    """A fresh interpreter imports, fits, saves and loads every estimator without loading pipeline modules."""
    result = subprocess.run([sys.executable, "-c", ISOLATION_SCRIPT], capture_output=True, text=True, cwd=ROOT,
                            env={"PYTHONPATH": str(ROOT), "PATH": ""}, timeout=300)
    assert result.returncode == 0, result.stderr
    modules = json.loads(result.stdout.splitlines()[-1])
    assert "dockxai.trees.nnrt" in modules and "dockxai.trees.ort" in modules
    loaded = [name for name in modules if name.startswith(PIPELINE)]
    assert loaded == [], f"dockxai.trees pulled in pipeline modules: {loaded}"


def test_every_builtin_kind_names_its_estimator_class():
    assert {name: kind.estimator_class().model_kind for name, kind in MODEL_KINDS.items()} == {
        "lmt": "lmt", "ort": "ort", "nnrt": "nnrt"}
    assert model_class("ort") is OptimalTreeRegressor
    with pytest.raises(ValueError, match="unknown model kind 'forest'; known kinds: lmt, ort, nnrt"):
        model_class("forest")


def test_a_new_kind_may_reuse_a_class_and_round_trips_through_a_file(tmp_path):
    try:
        assert register_kind("dagger-lmt", "dockxai.trees.lmt", "LinearModelTreeRegressor") == ModelKind(
            "dagger-lmt", "dockxai.trees.lmt", "LinearModelTreeRegressor")
        X = np.random.default_rng(1).normal(size=(300, 2))
        model = LinearModelTreeRegressor(max_leaves=2).fit(X, np.abs(X[:, 0]))
        path = save_model(model, tmp_path / "m.json", provenance={}, kind="dagger-lmt")
        assert json.loads(path.read_text())["kind"] == "dagger-lmt"
        np.testing.assert_array_equal(load_model(path).predict(X), model.predict(X))
        with pytest.raises(ValueError, match="already registered"):
            register_kind("dagger-lmt", "dockxai.trees.ort", "OptimalTreeRegressor")
        with pytest.raises(ValueError, match="not the estimator of a registered model kind"):
            save_model(model, tmp_path / "n.json", provenance={}, kind="ort")
    finally:
        MODEL_KINDS.pop("dagger-lmt", None)


def random_tree(rng, n_features, n_outputs, n_splits):
    """A random TreeArrays grown by splitting random leaves at thresholds drawn from N(0, 1)."""
    left, right, feature, threshold = [LEAF], [LEAF], [LEAF], [np.nan]
    for _ in range(n_splits):
        leaves = [node for node in range(len(left)) if left[node] == LEAF]
        node = int(rng.choice(leaves))
        left[node], right[node] = len(left), len(left) + 1
        feature[node], threshold[node] = int(rng.integers(n_features)), float(rng.normal())
        left += [LEAF, LEAF]
        right += [LEAF, LEAF]
        feature += [LEAF, LEAF]
        threshold += [np.nan, np.nan]
    n_nodes = len(left)
    is_leaf = np.array(left) == LEAF
    return TreeArrays(
        children_left=np.array(left), children_right=np.array(right), feature=np.array(feature),
        threshold=np.array(threshold),
        intercept=np.where(is_leaf[:, None], rng.normal(size=(n_nodes, n_outputs)), 0.0),
        coef=np.where(is_leaf[:, None, None], rng.normal(size=(n_nodes, n_outputs, n_features)), 0.0),
        n_node_samples=np.zeros(n_nodes, dtype=np.int64),
    )


def reference_leaf(tree, x):
    """The leaf of one row by a plain walk: left when x[feature] <= threshold (NaN compares false: right)."""
    node = 0
    while tree.children_left[node] != LEAF:
        node = tree.children_left[node] if x[tree.feature[node]] <= tree.threshold[node] else tree.children_right[node]
    return node


@pytest.mark.parametrize("seed", range(5))
def test_compiled_routing_equals_a_plain_walk_and_numpy_leaf_models(seed):
    rng = np.random.default_rng(seed)
    n_features, n_outputs = int(rng.integers(1, 6)), int(rng.integers(1, 4))
    tree = random_tree(rng, n_features, n_outputs, n_splits=int(rng.integers(0, 40)))
    tree.validate()
    X = rng.normal(size=(2000, n_features))
    X[rng.uniform(size=X.shape) < 0.05] = np.nan
    X[:20] = tree.threshold[np.flatnonzero(tree.feature != LEAF)[:1]].sum()  # rows on a threshold go left
    leaves = np.array([reference_leaf(tree, x) for x in X])
    np.testing.assert_array_equal(tree.apply(X), leaves)
    expected = np.einsum("nkp,np->nk", tree.coef[leaves], X) + tree.intercept[leaves]
    np.testing.assert_allclose(tree.predict(X), expected, rtol=1e-12, atol=1e-12, equal_nan=True)
    finite = ~np.isnan(X).any(axis=1)
    assert np.all(np.isfinite(tree.predict(X)[finite]))
    assert tree.predict(X[:0]).shape == (0, n_outputs) and tree.apply(np.asfortranarray(X)).tolist() == leaves.tolist()
