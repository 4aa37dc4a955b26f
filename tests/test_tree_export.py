"""Model files (checksummed JSON) and the text and Graphviz exporters."""

import json
import shutil
import subprocess

import numpy as np
import pytest

from dockxai.trees import LinearModelTreeRegressor, TreeArrays, export_graphviz, export_text, load_model, save_model
from dockxai.trees.export import checksum
from dockxai.trees.structure import LEAF

PROVENANCE = {"stage": "test", "seed": 0}


def small_tree():
    """Root splits on x1 <= 0.5; left leaf y = 1 + 2 x0, right leaf y = -0.25 x1."""
    return TreeArrays(
        children_left=np.array([1, LEAF, LEAF]),
        children_right=np.array([2, LEAF, LEAF]),
        feature=np.array([1, LEAF, LEAF]),
        threshold=np.array([0.5, np.nan, np.nan]),
        intercept=np.array([[0.0], [1.0], [0.0]]),
        coef=np.array([[[0.0, 0.0]], [[2.0, 0.0]], [[0.0, -0.25]]]),
        n_node_samples=np.array([10, 6, 4]),
    )


@pytest.fixture(scope="module")
def fitted():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(800, 3)) * [10, 1, 0.1]
    Y = np.column_stack([np.abs(X[:, 0]) + X[:, 1], np.sin(X[:, 2] * 10)])
    return LinearModelTreeRegressor(max_leaves=6, random_state=0).fit(X, Y), X


def test_save_and_load_give_identical_predictions(tmp_path, fitted):
    model, X = fitted
    path = save_model(model, tmp_path / "models" / "lmt.json", provenance=PROVENANCE)
    again = load_model(path)
    assert type(again) is LinearModelTreeRegressor
    np.testing.assert_array_equal(again.predict(X), model.predict(X))
    document = json.loads(path.read_text())
    assert (document["format"], document["version"], document["kind"]) == ("dockxai-model", 1, "lmt")
    assert document["provenance"] == PROVENANCE
    assert list(tmp_path.joinpath("models").iterdir()) == [path]  # no temporary file left behind


def rewrite(path, change):
    document = json.loads(path.read_text())
    change(document)
    path.write_text(json.dumps(document))


def recompute_checksum(document):
    document["checksum"] = checksum(document["kind"], document["payload"])


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d["payload"]["tree"]["coef"][1][0].__setitem__(0, 123.0), "checksum mismatch"),
        (lambda d: d["payload"]["params"].update(max_leaves=2), "checksum mismatch"),
        (lambda d: d.update(format="something-else"), "not a dockxai-model file"),
        (lambda d: d.update(version=2), "version 2"),
        (lambda d: d.pop("checksum"), "keys"),
        (lambda d: (d.update(kind="forest"), recompute_checksum(d)), "unknown model kind 'forest'"),
        (lambda d: (d["payload"]["tree"]["children_right"].__setitem__(0, 1), recompute_checksum(d)),
         "invalid lmt model"),
        (lambda d: (d["payload"].update(input_scale=[1.0, -1.0, 1.0]), recompute_checksum(d)), "input_scale"),
    ],
)
def test_tampered_or_foreign_documents_are_rejected(tmp_path, fitted, change, message):
    path = save_model(fitted[0], tmp_path / "lmt.json", provenance=PROVENANCE)
    rewrite(path, change)
    with pytest.raises(ValueError, match=message) as error:
        load_model(path)
    assert str(path) in str(error.value)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"\x89PNG\r\n", "not a JSON model file"),
        (b'{"format": "dockxai-mod', "not a JSON model file"),
        (b"[1, 2, 3]", "not a dockxai-model file"),
        (b'{"hello": "world"}', "not a dockxai-model file"),
    ],
)
def test_corrupt_files_are_rejected(tmp_path, content, message):
    path = tmp_path / "model.json"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=message):
        load_model(path)


def test_missing_file_is_reported(tmp_path):
    with pytest.raises(ValueError, match="model file not found"):
        load_model(tmp_path / "absent.json")


def test_only_registered_models_can_be_saved(tmp_path):
    with pytest.raises(ValueError, match="not the estimator of a registered model kind"):
        save_model(object(), tmp_path / "x.json", provenance=PROVENANCE)


def test_export_text_of_a_small_tree():
    expected = (
        "|--- speed <= 0.5\n"
        "|   |--- leaf 1: 6 samples\n"
        "|   |       thrust = 1 + 2 * heading\n"
        "|--- speed >  0.5\n"
        "|   |--- leaf 2: 4 samples\n"
        "|   |       thrust = 0 - 0.25 * speed\n"
    )
    assert export_text(small_tree(), feature_names=["heading", "speed"], output_names=["thrust"]) == expected


def test_export_text_of_a_model_is_in_raw_units(fitted):
    model, _ = fitted
    text = export_text(model, precision=6)
    raw = model.raw_tree()
    assert text.count("|--- leaf ") == raw.n_leaves
    for node in np.flatnonzero(raw.feature != LEAF):
        assert f"x{raw.feature[node]} <= {raw.threshold[node]:.6g}\n" in text
    assert text.count(" = ") == raw.n_leaves * 2
    with pytest.raises(ValueError, match="feature_names has 2 names but the tree has 3"):
        export_text(model, feature_names=["a", "b"])


def test_export_graphviz_of_a_small_tree():
    dot = export_graphviz(small_tree(), feature_names=["heading", "speed"], output_names=["thrust"])
    assert dot.startswith("digraph Tree {") and dot.rstrip().endswith("}")
    assert '0 [label="speed <= 0.5\\nsamples = 10"];' in dot
    assert "0 -> 1 [" in dot and "0 -> 2 [" in dot and dot.count("->") == 2
    assert "thrust = 1 + 2 * heading" in dot and "thrust = 0 - 0.25 * speed" in dot


@pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz `dot` is not installed")
def test_graphviz_accepts_the_dot_source(fitted):
    result = subprocess.run(["dot", "-Tsvg"], input=export_graphviz(fitted[0]), capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def test_objects_without_tree_arrays_cannot_be_exported():
    with pytest.raises(ValueError, match="cannot export a dict"):
        export_text({})


def signed_terms(text):
    """[(sign * coefficient, factor text)] of `c0 + c1 * f1 - c2 * f2 ...` (a leading constant has factor "")."""
    text = text.strip()
    sign = 1.0
    if text.startswith("-"):
        sign, text = -1.0, text[1:]
    terms = []
    for index, part in enumerate(text.replace(" - ", " + -").split(" + ")):
        negative = part.startswith("-")
        number, _, factor = part.lstrip("-").partition(" * ")
        value = float(number) * (-1.0 if negative else 1.0) * (sign if index == 0 else 1.0)
        terms.append((value, factor))
    return terms


def evaluate_hyperplane_text(text, x, names):
    """Prediction for raw row x read off export_text of an NNRT: walk the printed rules, apply the leaf formula."""
    planes, taken, lines = {}, [], text.splitlines()[1:]
    for number, line in enumerate(lines):
        depth = line.count("|   ")
        body = line.split("|--- ", 1)[1] if "|--- " in line else None
        if body is not None and body.startswith("[h"):
            node = int(body[2:body.index("]")])
            rest = body[body.index("]") + 2:]
            test = "<" if " < " in rest else ">="
            form, _, bound = rest.rpartition(f" {test} ")
            value = sum(c * x[names.index(f)] for c, f in signed_terms(form)) - float(bound)
            planes[node] = value
            del taken[depth:]
            taken.append(value < 0 if test == "<" else value >= 0)
        elif body is not None and body.startswith("leaf") and all(taken[:depth]):
            formula = lines[number + 1].split(" = ", 1)[1]
            total = 0.0
            for coefficient, factor in signed_terms(formula):
                product = 1.0
                for hinge in filter(None, factor.split(" * ")):
                    product *= abs(planes[int(hinge.strip("|h"))])
                total += coefficient * product
            return total
    raise AssertionError("no leaf reached")


def test_export_text_of_an_nnrt_reproduces_its_predictions():
    from dockxai.trees import NNRTRegressor

    from .test_nnrt import random_payload

    payload = random_payload(depth=3, n_features=4, seed=2)
    payload["feature_names_in"] = ["u", "v", "r", "psi"]
    payload["output_names"] = ["f3"]
    model = NNRTRegressor.from_payload(payload)
    rng = np.random.default_rng(3)
    X = np.asarray(payload["input_min"]) + rng.uniform(0, 1, size=(200, 4)) * np.asarray(payload["input_range"])
    text = export_text(model, precision=17)
    assert text.count("|--- leaf ") == 8 and text.count("|--- [h") == 14 and "f3 = " in text
    expected = model.predict(X)
    printed = [evaluate_hyperplane_text(text, x, ["u", "v", "r", "psi"]) for x in X]
    np.testing.assert_allclose(printed, expected, rtol=1e-9, atol=1e-9)
    assert len(np.unique(model.apply(X))) >= 5
    short = export_text(model)
    assert "[h0] " in short and " < " in short and " >= " in short and "|h0| * |h1|" in short
    dot = export_graphviz(model)
    assert dot.count("->") == 14 and dot.count("style=rounded") == 8
