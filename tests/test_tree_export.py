"""Model files (checksummed JSON) and the text and Graphviz exporters."""

import json
import re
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


def _refusal(path) -> str:
    with pytest.raises(ValueError) as caught:
        load_model(path)
    assert "\n" not in str(caught.value)
    return str(caught.value)


def test_every_refusal_of_a_model_file_is_its_whole_line(tmp_path, fitted, monkeypatch):
    """Each check of read_model_document and load_model, with its message whole: the file, the problem, the fix."""
    from dockxai.trees import export
    from dockxai.trees.kinds import MODEL_KINDS

    saved = save_model(fitted[0], tmp_path / "lmt.json", provenance=PROVENANCE)
    good = json.loads(saved.read_text())
    kinds = ", ".join(MODEL_KINDS)

    def variant(change, *, fix_checksum=True, name="m.json"):
        document = json.loads(json.dumps(good))
        change(document)
        if fix_checksum:
            recompute_checksum(document)
        path = tmp_path / name
        path.write_text(json.dumps(document))
        return path

    path = variant(lambda d: None)
    assert type(load_model(path)) is LinearModelTreeRegressor
    absent = tmp_path / "absent.json"
    assert _refusal(absent) == f"{absent}: model file not found; fit the model first"
    for content in (b"\x89PNG\r\n", b'{"format": "dockxai-mod', b"[" * 100_000 + b"]" * 100_000):
        path.write_bytes(content)
        text = _refusal(path)
        assert text.startswith(f"{path}: not a JSON model file (") and text.endswith("); refit the model")
        assert "()" not in text
    for number in ("NaN", "Infinity", "-Infinity", "1e999", "-1e999"):
        path.write_text(saved.read_text().replace('"seed": 0', f'"seed": {number}'))
        assert _refusal(path) == f"{path}: holds {number}, not a finite number; refit the model"
    path.write_text(saved.read_text().replace('"seed": 0', '"seed": 0.25'))
    assert json.loads(path.read_text())["provenance"]["seed"] == 0.25 and load_model(path) is not None  # finite floats load
    for text in ("[1, 2]", '{"hello": "world"}', json.dumps({**good, "format": "dockxai-modelX"})):
        path.write_text(text)
        assert _refusal(path) == f"{path}: not a dockxai-model file; pass a model written by dockxai"
    path = variant(lambda d: d.update(extra=1))
    assert _refusal(path) == (f"{path}: model document keys {sorted([*good, 'extra'])} are not {sorted(good)}; "
                              "refit the model")
    path = variant(lambda d: d.update(version=3))
    assert _refusal(path) == (f"{path}: model file version 3 was written by a newer dockxai (this one reads version 1); "
                              "upgrade dockxai or refit the model with this one")
    for version in (0, "1", 1.0, True, None):
        path = variant(lambda d, v=version: d.update(version=v))
        assert _refusal(path) == f"{path}: model file version {version!r} is not 1; refit with this dockxai"
    for kind in ("forest", 3, None, ["lmt"]):
        path = variant(lambda d, k=kind: d.update(kind=k), fix_checksum=False)
        assert _refusal(path) == f"{path}: unknown model kind {kind!r}; known kinds: {kinds}"
    path = variant(lambda d: d["payload"]["params"].update(max_leaves=2), fix_checksum=False)
    assert _refusal(path) == f"{path}: checksum mismatch, the file was changed after it was saved; refit the model"
    for payload in ([1, 2], "payload", None):
        path = variant(lambda d, p=payload: d.update(payload=p, checksum=checksum(d["kind"], {"p": p})), fix_checksum=False)
        assert _refusal(path) == f"{path}: checksum mismatch, the file was changed after it was saved; refit the model"
    for provenance in ([1], "made by hand", None):
        path = variant(lambda d, p=provenance: d.update(provenance=p))
        assert _refusal(path) == f"{path}: provenance must be a JSON object; refit the model"
    path = variant(lambda d: d["payload"].update(extra=1))
    assert _refusal(path).startswith(f"{path}: invalid lmt model (payload has missing keys [] and unknown keys ['extra'])")
    assert _refusal(path).endswith("; refit the model")

    # Refused before reading: a file over the size cap, or one whose parsing would not fit in memory.
    path = variant(lambda d: None)
    size = path.stat().st_size
    monkeypatch.setattr(export, "MAX_FILE_BYTES", size - 1)
    assert _refusal(path) == (f"{path}: {size / 2**20:.0f} MB, more than the 0 MB a model file may hold; "
                              "pass a model written by dockxai")
    monkeypatch.setattr(export, "MAX_FILE_BYTES", size)
    assert type(load_model(path)) is LinearModelTreeRegressor  # at the cap itself it loads
    monkeypatch.setattr(export, "available_memory", lambda: size * export.JSON_PARSE - 1)
    assert _refusal(path) == (f"{path}: reading its {export.format_bytes(size)} would take about "
                              f"{export.format_bytes(size * export.JSON_PARSE)} of memory, more than the "
                              f"{export.format_bytes(size * export.JSON_PARSE - 1)} available; free memory and rerun")
    monkeypatch.setattr(export, "available_memory", lambda: size * export.JSON_PARSE)
    assert type(load_model(path)) is LinearModelTreeRegressor
    monkeypatch.setattr(export, "available_memory", lambda: None)
    assert type(load_model(path)) is LinearModelTreeRegressor


def test_a_saved_model_file_is_the_documented_document(tmp_path, fitted, monkeypatch):
    """The file save_model writes: sorted keys, one-space indent, a final newline, the checksum of the
    canonical JSON of kind and payload (hashlib here), the kind given or the estimator's own; and the
    size cap, checked before anything is written."""
    import hashlib

    from dockxai.trees import export

    model = fitted[0]
    path = save_model(model, tmp_path / "lmt.json", provenance=PROVENANCE)
    text = path.read_text()
    document = json.loads(text)
    assert text == json.dumps(document, indent=1, sort_keys=True) + "\n"
    canonical = json.dumps({"kind": "lmt", "payload": model.to_payload()}, sort_keys=True, separators=(",", ":"))
    assert document["checksum"] == hashlib.sha256(canonical.encode()).hexdigest() == checksum("lmt", model.to_payload())
    canonical = b'{"kind":"lmt","payload":{"a":[1.5,null],"b":1}}'
    assert checksum("lmt", {"b": 1, "a": [1.5, None]}) == hashlib.sha256(canonical).hexdigest()
    with pytest.raises(ValueError):
        checksum("lmt", {"a": float("nan")})  # no NaN in canonical JSON
    from dockxai.trees.kinds import MODEL_KINDS

    with pytest.raises(ValueError) as caught:
        save_model(model, tmp_path / "ort.json", provenance=PROVENANCE, kind="ort")
    assert str(caught.value) == ("LinearModelTreeRegressor is not the estimator of a registered model kind (kind 'ort'); "
                                 f"known kinds: {', '.join(MODEL_KINDS)}")
    with pytest.raises(ValueError, match=r"^object is not the estimator of a registered model kind \(kind None\)"):
        save_model(object(), tmp_path / "x.json", provenance=PROVENANCE)
    monkeypatch.setattr(export, "MAX_FILE_BYTES", len(text) - 2)
    with pytest.raises(ValueError, match=r"^the model file would hold 0 MB, more than the 0 MB a model file may; "
                                         "grow a smaller tree$"):
        save_model(model, tmp_path / "big.json", provenance=PROVENANCE)
    assert not (tmp_path / "big.json").exists()
    monkeypatch.setattr(export, "MAX_FILE_BYTES", len(text) - 1)  # the text without its final newline fits
    assert save_model(model, tmp_path / "fits.json", provenance=PROVENANCE).read_text() == text


def test_the_payload_checks_accept_exactly_their_fields():
    """The helpers every kind's from_payload validates with: each refuses what is not its field, naming it."""
    from dockxai.trees.export import (
        check_leaf_features,
        holds_non_number,
        payload_count,
        payload_estimator,
        payload_fields,
        payload_floats,
        payload_header,
        payload_names,
    )

    payload_fields({"a": 1, "b": 2}, ("b", "a"))
    with pytest.raises(ValueError, match=r"^payload must be a dict, got list$"):
        payload_fields([1], ("a",))
    with pytest.raises(ValueError, match=r"^payload has missing keys \['b'\] and unknown keys \['c', 'd'\]$"):
        payload_fields({"a": 1, "c": 2, "d": 3}, ("a", "b"))

    assert payload_count({"n": 1}, "n") == 1 and payload_count({"n": 7}, "n") == 7
    for bad in (0, -2, True, 1.0, "3", None):
        with pytest.raises(ValueError, match=rf"^payload field 'n' must be a positive integer, got {bad!r}$"):
            payload_count({"n": bad}, "n")

    array = payload_floats({"x": [[1, 2.5], [0, -3]]}, "x", (2, 2))
    assert array.dtype == np.float64 and array.tolist() == [[1.0, 2.5], [0.0, -3.0]]
    for bad in ([[1, True], [0, 1]], "ab", [[1, "x"], [3, 4]], [[1, "2"], [3, 4]], [[1, None], [3, 4]], [[1, 2], [3]],
                "12", None):
        with pytest.raises(ValueError, match=r"^payload field 'x' must be "):
            payload_floats({"x": bad}, "x", (2, 2))
    with pytest.raises(ValueError, match=r"^payload field 'x' must be finite numbers of shape \(2,\), got shape \(3,\)$"):
        payload_floats({"x": [1, 2, 3]}, "x", (2,))
    with pytest.raises(ValueError, match=r"^payload field 'x' must be finite numbers of shape \(2,\), got shape \(2,\)$"):
        payload_floats({"x": [1, 1e308 * 10]}, "x", (2,))
    with pytest.raises(ValueError, match=r"^payload field 'x' must be a list of numbers$"):
        payload_floats({"x": [[0, 1], [False, 1]]}, "x", (2, 2))
    assert holds_non_number(True) and holds_non_number([1, [2, [False]]]) and holds_non_number([1, ["2"]])
    assert holds_non_number(None) and holds_non_number("1.5") and holds_non_number(np.array(["1"]))
    assert not holds_non_number([1, [2.0, [3]]]) and not holds_non_number(1) and not holds_non_number([])
    assert not holds_non_number(np.array([[1.0, 2.0]])) and not holds_non_number(np.float64(2.0))

    assert payload_names({"names": None}, "names", 3) is None
    assert payload_names({"names": ["a", "b"]}, "names", 2) == ["a", "b"]
    for bad in (["a"], ["a", 2], "ab", {"a": 1}):
        with pytest.raises(ValueError, match=r"^payload field 'names' must be null or a list of 2 strings$"):
            payload_names({"names": bad}, "names", 2)

    model, X = LinearModelTreeRegressor(max_leaves=2, random_state=np.random.RandomState(0)), np.arange(20.0).reshape(10, 2)
    header = payload_header(model.fit(X, X[:, 0]))
    assert header["params"]["random_state"] is None and header["params"]["max_leaves"] == 2  # a generator is not kept
    assert header["n_features_in"] == 2 and header["feature_names_in"] is None
    kept = payload_header(LinearModelTreeRegressor(max_leaves=2, random_state=5).fit(X, X[:, 0]))
    assert kept["params"]["random_state"] == 5
    import pandas as pd

    named = payload_header(LinearModelTreeRegressor(max_leaves=2).fit(pd.DataFrame(X, columns=["u", "v"]), X[:, 0]))
    assert named["feature_names_in"] == ["u", "v"]

    params = LinearModelTreeRegressor().get_params()
    built = payload_estimator(LinearModelTreeRegressor, {"params": {**params, "max_leaves": 3}}, ("params",))
    assert type(built) is LinearModelTreeRegressor and built.get_params() == {**params, "max_leaves": 3}
    keys = sorted(params)
    for bad in ([1], {**params, "extra": 1}, {k: v for k, v in params.items() if k != "max_leaves"}):
        with pytest.raises(ValueError, match=rf"^payload params must be a dict with keys {re.escape(str(keys))}$"):
            payload_estimator(LinearModelTreeRegressor, {"params": bad}, ("params",))
    older = {k: v for k, v in params.items() if k != "max_leaves"}  # a file from before max_leaves existed
    assert payload_estimator(LinearModelTreeRegressor, {"params": older}, ("params",), ("max_leaves",)).max_leaves == \
        params["max_leaves"]
    switch = next(name for name, value in params.items() if isinstance(value, bool))
    number = next(name for name, value in params.items() if isinstance(value, int) and not isinstance(value, bool))
    with pytest.raises(ValueError, match=rf"^payload param '{switch}' is 1, not a value of its kind$"):
        payload_estimator(LinearModelTreeRegressor, {"params": {**params, switch: 1}}, ("params",))
    with pytest.raises(ValueError, match=rf"^payload param '{number}' is True, not a value of its kind$"):
        payload_estimator(LinearModelTreeRegressor, {"params": {**params, number: True}}, ("params",))
    with pytest.raises(ValueError, match=r"^payload has missing keys \['params'\]"):
        payload_estimator(LinearModelTreeRegressor, {}, ("params",))

    tree = small_tree()  # leaf 1 uses x0, leaf 2 uses x1: one feature each
    check_leaf_features(tree, None)
    check_leaf_features(tree, 1)
    wide = small_tree()
    wide.coef[2, 0] = [0.5, -0.25]
    check_leaf_features(wide, 2)
    with pytest.raises(ValueError, match=r"^leaf 2 uses 2 features, more than max_leaf_features=1$"):
        check_leaf_features(wide, 1)
    wide.coef[0, 0] = [1.0, 1.0]  # the root is no leaf: its coefficients do not count
    check_leaf_features(wide, 2)


def test_an_error_is_named_by_its_first_line_or_its_type():
    from dockxai.trees.export import _one_line

    assert _one_line(ValueError("  bad tree\nat node 3 ")) == "bad tree"
    assert _one_line(ValueError()) == "ValueError" and _one_line(TypeError("  ")) == "TypeError"


def test_a_model_file_holds_no_nan(tmp_path, fitted):
    """JSON has no NaN: a provenance (or payload) holding one is refused and nothing is written."""
    with pytest.raises(ValueError):
        save_model(fitted[0], tmp_path / "nan.json", provenance={"score": float("nan")})
    assert not (tmp_path / "nan.json").exists()


def test_the_size_cap_names_the_sizes_in_mb(tmp_path, fitted, monkeypatch):
    """With a 1 MB cap: a 2 MB model is refused before writing and a 2 MB file before reading, each
    naming both sizes in MB."""
    from dockxai.trees import export

    monkeypatch.setattr(export, "MAX_FILE_BYTES", 2**20)
    pad = "x" * (2 * 2**20 + 100_000)
    with pytest.raises(ValueError) as caught:
        save_model(fitted[0], tmp_path / "big.json", provenance={"pad": pad})
    assert str(caught.value) == "the model file would hold 2 MB, more than the 1 MB a model file may; grow a smaller tree"
    monkeypatch.setattr(export, "MAX_FILE_BYTES", 64 * 2**20)
    path = save_model(fitted[0], tmp_path / "big.json", provenance={"pad": pad})
    monkeypatch.setattr(export, "MAX_FILE_BYTES", 2**20)
    assert _refusal(path) == f"{path}: 2 MB, more than the 1 MB a model file may hold; pass a model written by dockxai"
