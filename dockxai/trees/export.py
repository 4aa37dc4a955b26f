"""Save and load fitted tree models as checksummed JSON, and print trees as text rules or Graphviz.

A model file is one JSON document:

    {"format": "dockxai-model", "version": 1, "kind": <a kind of dockxai.trees.kinds, e.g. "lmt">,
     "payload": <the estimator's to_payload()>, "provenance": <a JSON-able record of what made it>,
     "checksum": <SHA-256 hex of the canonical JSON of {"kind": ..., "payload": ...}>}

Canonical JSON is sorted keys, no spaces, no NaN. Loading never executes code: it checks the
format, version, kind and checksum, then hands the payload to the kind's `from_payload`, which
validates it. Any estimator whose class is registered in `dockxai.trees.kinds` (with
`to_payload` and `from_payload`) can be saved.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dockxai.atomic import atomic_path
from dockxai.memory import JSON_PARSE, available_memory, format_bytes
from dockxai.trees.kinds import MODEL_KINDS, model_class
from dockxai.trees.structure import LEAF, TreeArrays, prediction_bounds

FORMAT = "dockxai-model"
VERSION = 1
MAX_FILE_BYTES = 64 * 2**20
"""Largest model file `save_model` writes and `load_model` reads (checked before reading): an ORT of
over 100 000 nodes, an LMT of five outputs of over 30 000, where the study's trees take kilobytes.
`load_model` also refuses a file whose parsing would not fit in the available memory
(`dockxai.memory`), and a tree of more than `dockxai.trees.structure.MAX_NODES` nodes."""

_DOCUMENT_KEYS = frozenset({"format", "version", "kind", "payload", "provenance", "checksum"})


def checksum(kind: str, payload: dict[str, Any]) -> str:
    """SHA-256 hex of the canonical JSON of kind and payload."""
    canonical = json.dumps({"kind": kind, "payload": payload}, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(canonical.encode()).hexdigest()


def save_model(model: Any, path: str | os.PathLike, *, provenance: dict[str, Any], kind: str | None = None) -> Path:
    """Write a fitted estimator to `path` as a dockxai model file of `kind`, atomically; returns the path.

    `kind` defaults to the estimator's `model_kind`; pass another registered kind of the same
    class to record how the model was made (e.g. a DAgger-trained ORT).
    """
    kind = getattr(model, "model_kind", None) if kind is None else kind
    if kind not in MODEL_KINDS or type(model) is not model_class(kind):
        raise ValueError(f"{type(model).__name__} is not the estimator of a registered model kind "
                         f"(kind {kind!r}); known kinds: {', '.join(MODEL_KINDS)}")
    payload = model.to_payload()
    document = {
        "format": FORMAT,
        "version": VERSION,
        "kind": kind,
        "payload": payload,
        "provenance": provenance,
        "checksum": checksum(kind, payload),
    }
    text = json.dumps(document, indent=1, sort_keys=True, allow_nan=False)
    if len(text) > MAX_FILE_BYTES:
        raise ValueError(f"the model file would hold {len(text) / 2**20:.0f} MB, more than the "
                         f"{MAX_FILE_BYTES // 2**20} MB a model file may; grow a smaller tree")
    with atomic_path(path) as temporary:
        temporary.write_text(text + "\n")
    return Path(path)


def load_model(path: str | os.PathLike) -> Any:
    """Read a model file written by `save_model`; raise ValueError naming the file if it is not one."""
    path = Path(path)
    document = read_model_document(path)
    kind, payload = document["kind"], document["payload"]
    try:
        return model_class(kind).from_payload(payload)
    except (ValueError, TypeError) as error:
        raise ValueError(f"{path}: invalid {kind} model ({_one_line(error)}); refit the model") from None


def read_model_document(path: str | os.PathLike) -> dict[str, Any]:
    """The checked JSON document of a model file (format, version, kind, checksum; the payload not yet
    validated), with its provenance. ValueError naming the file otherwise.

    Refused before parsing: a file larger than MAX_FILE_BYTES. Refused while parsing: NaN, Infinity
    and numbers beyond the float range (JSON has none; a finite model never needs them).
    """
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ValueError(f"{path}: {size / 2**20:.0f} MB, more than the {MAX_FILE_BYTES // 2**20} MB a model file "
                             "may hold; pass a model written by dockxai")
        available = available_memory()
        if available is not None and size * JSON_PARSE > available:
            raise ValueError(f"{path}: reading its {format_bytes(size)} would take about "
                             f"{format_bytes(size * JSON_PARSE)} of memory, more than the {format_bytes(available)} "
                             "available; free memory and rerun")
        document = json.loads(path.read_bytes(), parse_constant=_refuse_constant, parse_float=_finite_float)
    except FileNotFoundError:
        raise ValueError(f"{path}: model file not found; fit the model first") from None
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as error:
        raise ValueError(f"{path}: not a JSON model file ({_one_line(error)}); refit the model") from None
    except _NotFinite as error:
        raise ValueError(f"{path}: holds {error}, not a finite number; refit the model") from None
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        raise ValueError(f"{path}: not a {FORMAT} file; pass a model written by dockxai")
    if set(document) != _DOCUMENT_KEYS:
        raise ValueError(f"{path}: model document keys {sorted(document)} are not {sorted(_DOCUMENT_KEYS)}; refit the model")
    version = document["version"]
    if type(version) is int and version > VERSION:
        raise ValueError(f"{path}: model file version {version} was written by a newer dockxai (this one reads version "
                         f"{VERSION}); upgrade dockxai or refit the model with this one")
    if type(version) is not int or version != VERSION:
        raise ValueError(f"{path}: model file version {version!r} is not {VERSION}; refit with this dockxai")
    kind, payload = document["kind"], document["payload"]
    if not isinstance(kind, str) or kind not in MODEL_KINDS:
        raise ValueError(f"{path}: unknown model kind {kind!r}; known kinds: {', '.join(MODEL_KINDS)}")
    if not isinstance(payload, dict) or checksum(kind, payload) != document["checksum"]:
        raise ValueError(f"{path}: checksum mismatch, the file was changed after it was saved; refit the model")
    if not isinstance(document["provenance"], dict):
        raise ValueError(f"{path}: provenance must be a JSON object; refit the model")
    return document


class _NotFinite(ValueError):
    pass


def _refuse_constant(name: str) -> None:
    raise _NotFinite(name)


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise _NotFinite(text)
    return value


def _one_line(error: Exception) -> str:
    text = str(error).strip()
    return text.splitlines()[0] if text else type(error).__name__


def export_text(
    model_or_tree: Any,
    feature_names: list[str] | None = None,
    output_names: list[str] | None = None,
    *,
    precision: int = 4,
) -> str:
    """The tree as indented rules (`|--- u <= 0.7`), each leaf followed by its model, in raw units.

    Axis-aligned trees (a TreeArrays, or a model with `raw_tree()`) print univariate tests and
    linear leaves, and a last line with the clip of a model's predictions (an ORT's
    `output_bounds_`) if it has one. Hyperplane trees (a model with `raw_splits()`, the NNRT) print each split as
    `[h_l] a_l . x < b_l` and each leaf as its hinge-product formula in `|h_l| = |a_l . x - b_l|`.
    Numbers get `precision` significant digits.
    """
    if hasattr(model_or_tree, "raw_splits"):
        return _hyperplane_text(model_or_tree, feature_names, output_names, precision)
    tree, features, outputs = _tree_and_names(model_or_tree, feature_names, output_names)
    lines = []
    stack = [(0, 0, "")]  # (node, depth, rule that leads to it)
    while stack:
        node, depth, rule = stack.pop()
        indent = "|   " * depth
        if rule:
            lines.append(f"{indent}|--- {rule}")
            indent += "|   "
        if tree.children_left[node] == LEAF:
            lines.append(f"{indent}|--- leaf {node}: {tree.n_node_samples[node]} samples")
            lines.extend(f"{indent}|       {equation}" for equation in _leaf_equations(tree, node, features, outputs, precision))
            continue
        name = features[tree.feature[node]]
        threshold = _number(tree.threshold[node], precision)
        child_depth = depth + 1 if rule else depth
        stack.append((tree.children_right[node], child_depth, f"{name} >  {threshold}"))
        stack.append((tree.children_left[node], child_depth, f"{name} <= {threshold}"))
    bounds = _bounds_note(model_or_tree, outputs, precision)
    return "\n".join(lines + ([bounds] if bounds else [])) + "\n"


def export_graphviz(
    model_or_tree: Any,
    feature_names: list[str] | None = None,
    output_names: list[str] | None = None,
    *,
    precision: int = 4,
) -> str:
    """Graphviz dot source of the tree: split tests on internal nodes, leaf models on leaves (raw units).

    Hyperplane trees (NNRT) are drawn as in `export_text`; the clip of a model's predictions, if
    it has one, labels the graph.
    """
    if hasattr(model_or_tree, "raw_splits"):
        return _hyperplane_graphviz(model_or_tree, feature_names, output_names, precision)
    tree, features, outputs = _tree_and_names(model_or_tree, feature_names, output_names)
    lines = ["digraph Tree {", 'node [shape=box, fontname="helvetica"];', 'edge [fontname="helvetica"];']
    for node in range(tree.n_nodes):
        samples = f"samples = {tree.n_node_samples[node]}"
        if tree.children_left[node] == LEAF:
            label = "\\n".join([f"leaf {node}", samples, *_leaf_equations(tree, node, features, outputs, precision)])
            lines.append(f'{node} [label="{_escape(label)}", style=rounded];')
            continue
        test = f"{features[tree.feature[node]]} <= {_number(tree.threshold[node], precision)}"
        lines.append(f'{node} [label="{_escape(test)}\\n{samples}"];')
        lines.append(f'{node} -> {tree.children_left[node]} [label="yes"];')
        lines.append(f'{node} -> {tree.children_right[node]} [label="no"];')
    bounds = _bounds_note(model_or_tree, outputs, precision)
    if bounds:
        lines.append(f'label="{_escape(bounds)}"; labelloc=b;')
    lines.append("}")
    return "\n".join(lines) + "\n"


def _bounds_note(model: Any, outputs: list[str], precision: int) -> str:
    """'every prediction of f3 is clipped to [lo, hi]' for a model with `output_bounds_`, else ''."""
    bounds = prediction_bounds(model)
    if bounds is None:
        return ""
    return (f"every prediction of {', '.join(outputs)} is clipped to [{_number(bounds[0], precision)}, "
            f"{_number(bounds[1], precision)}], its training range")


def _hyperplane_parts(model: Any, feature_names: list[str] | None, output_names: list[str] | None):
    """(weights, offsets, intercept, coef, depth, feature names, output name) of a hyperplane tree, raw units."""
    weights, offsets = model.raw_splits()
    intercept, coef = model.raw_leaves()
    features = _names(feature_names, getattr(model, "feature_names_in_", None), "x", weights.shape[1], "feature_names")
    output = _names(output_names, getattr(model, "output_names_", None), "y", 1, "output_names")[0]
    return weights, offsets, intercept, coef, coef.shape[1], features, output


def _hyperplane_text(model: Any, feature_names: list[str] | None, output_names: list[str] | None,
                     precision: int) -> str:
    """export_text of a fixed-depth hyperplane tree in heap order (children of l: 2l + 1, 2l + 2)."""
    weights, offsets, intercept, coef, depth, features, output = _hyperplane_parts(model, feature_names, output_names)
    lines = ["# h_l = a_l . x - b_l at node l (raw units, |a_l| = 1); a row goes left where h_l < 0"]

    def walk(node: int, level: int, path: list[int]) -> None:
        indent = "|   " * level
        if level == depth:
            leaf = node - (2**depth - 1)
            lines.append(f"{indent}|--- leaf {leaf}")
            lines.append(f"{indent}|       {output} = {_hinge_formula(intercept[leaf], coef[leaf], path, precision)}")
            return
        plane = linear_form(weights[node], features, precision)
        bound = _number(offsets[node], precision)
        for child, test in ((2 * node + 1, "<"), (2 * node + 2, ">=")):
            lines.append(f"{indent}|--- [h{node}] {plane} {test} {bound}")
            walk(child, level + 1, [*path, node])

    walk(0, 0, [])
    return "\n".join(lines) + "\n"


def _hyperplane_graphviz(model: Any, feature_names: list[str] | None, output_names: list[str] | None,
                         precision: int) -> str:
    """export_graphviz of a fixed-depth hyperplane tree; node ids are heap ids."""
    weights, offsets, intercept, coef, depth, features, output = _hyperplane_parts(model, feature_names, output_names)
    lines = ["digraph Tree {", 'node [shape=box, fontname="helvetica"];', 'edge [fontname="helvetica"];']
    n_internal = 2**depth - 1
    for node in range(n_internal):
        test = f"[h{node}] {linear_form(weights[node], features, precision)} < {_number(offsets[node], precision)}"
        lines.append(f'{node} [label="{_escape(test)}"];')
        lines.append(f'{node} -> {2 * node + 1} [label="yes"];')
        lines.append(f'{node} -> {2 * node + 2} [label="no"];')
    for leaf in range(2**depth):
        node, path = leaf + n_internal, []
        while node > 0:
            node = (node - 1) // 2
            path.insert(0, node)
        label = f"leaf {leaf}\\n{output} = {_hinge_formula(intercept[leaf], coef[leaf], path, precision)}"
        lines.append(f'{leaf + n_internal} [label="{_escape(label)}", style=rounded];')
    lines.append("}")
    return "\n".join(lines) + "\n"


def _hinge_formula(intercept: float, coef: np.ndarray, path: list[int], precision: int) -> str:
    """`0.1 + 0.5 * |h0| - 0.3 * |h0| * |h2|`: coef[i] weighs the hinge product down to path[i]."""
    terms = [_number(intercept, precision)]
    for i, weight in enumerate(coef):
        if weight != 0.0:
            hinges = " * ".join(f"|h{node}|" for node in path[: i + 1])
            terms.append(f"{'-' if weight < 0 else '+'} {_number(abs(weight), precision)} * {hinges}")
    return " ".join(terms)


def linear_form(weights: np.ndarray, features: Sequence[str], precision: int = 4) -> str:
    """`0.7071 * u - 0.7071 * v` for the nonzero weights."""
    terms = []
    for weight, name in zip(weights, features):
        if weight != 0.0:
            magnitude = f"{_number(abs(weight), precision)} * {name}"
            terms.append(("-" if weight < 0 else "") + magnitude if not terms else
                         f"{'-' if weight < 0 else '+'} {magnitude}")
    return " ".join(terms) if terms else "0"


def _tree_and_names(
    model_or_tree: Any, feature_names: list[str] | None, output_names: list[str] | None
) -> tuple[TreeArrays, list[str], list[str]]:
    if isinstance(model_or_tree, TreeArrays):
        tree = model_or_tree
        known_features, known_outputs = None, None
    elif hasattr(model_or_tree, "raw_tree"):
        tree = model_or_tree.raw_tree()
        known_features = getattr(model_or_tree, "feature_names_in_", None)
        known_outputs = getattr(model_or_tree, "output_names_", None)
    else:
        raise ValueError(f"cannot export a {type(model_or_tree).__name__}; pass a TreeArrays or a fitted tree model")
    features = _names(feature_names, known_features, "x", tree.n_features, "feature_names")
    outputs = _names(output_names, known_outputs, "y", tree.n_outputs, "output_names")
    return tree, features, outputs


def _names(given: Any, known: Any, prefix: str, count: int, argument: str) -> list[str]:
    names = given if given is not None else known
    if names is None:
        return [f"{prefix}{index}" for index in range(count)]
    names = [str(name) for name in names]
    if len(names) != count:
        raise ValueError(f"{argument} has {len(names)} names but the tree has {count}; pass one name each")
    return names


def _leaf_equations(tree: TreeArrays, node: int, features: list[str], outputs: list[str], precision: int) -> list[str]:
    equations = []
    for output, name in enumerate(outputs):
        terms = [_number(tree.intercept[node, output], precision)]
        for feature, weight in enumerate(tree.coef[node, output]):
            if weight != 0.0:
                sign = "-" if weight < 0 else "+"
                terms.append(f"{sign} {_number(abs(weight), precision)} * {features[feature]}")
        equations.append(f"{name} = {' '.join(terms)}")
    return equations


def _number(value: float, precision: int) -> str:
    return f"{float(value):.{precision}g}"


def _escape(label: str) -> str:
    return label.replace('"', '\\"')


def payload_header(estimator: Any) -> dict[str, Any]:
    """The fields every payload starts with: params (a random generator saved as None: it does
    not affect prediction) and the input names and count."""
    params = estimator.get_params()
    if not isinstance(params.get("random_state"), (int, type(None))):
        params["random_state"] = None
    names = getattr(estimator, "feature_names_in_", None)
    return {
        "params": params,
        "n_features_in": int(estimator.n_features_in_),
        "feature_names_in": None if names is None else [str(name) for name in names],
    }


def payload_estimator(cls: type, payload: Any, keys: tuple[str, ...], added_params: tuple[str, ...] = ()) -> Any:
    """Check that `payload` has exactly `keys`, and build an unfitted `cls` from its "params".

    `added_params` may be missing from older files; they then take their defaults (a parameter
    added later must default to what the older code did, or to a change the fit alone sees).
    """
    payload_fields(payload, keys)
    params = payload["params"]
    defaults = cls().get_params()
    expected = set(defaults)
    if not isinstance(params, dict) or not expected - set(added_params) <= set(params) <= expected:
        raise ValueError(f"payload params must be a dict with keys {sorted(expected)}")
    for name, value in params.items():  # JSON true is no number, nor a number a switch
        if isinstance(value, bool) != isinstance(defaults[name], bool):
            raise ValueError(f"payload param {name!r} is {value!r}, not a value of its kind")
    return cls(**params)


def check_leaf_features(tree: TreeArrays, max_leaf_features: int | None) -> None:
    """Raise ValueError if a leaf model of `tree` uses more than `max_leaf_features` features
    (nonzero coefficients of one output); None: no limit."""
    if max_leaf_features is None:
        return
    used = np.count_nonzero(tree.coef[tree.children_left == LEAF], axis=2)
    if used.size and used.max() > max_leaf_features:
        leaf = int(np.flatnonzero(tree.children_left == LEAF)[np.argmax(used.max(axis=1))])
        raise ValueError(f"leaf {leaf} uses {int(used.max())} features, more than max_leaf_features="
                         f"{max_leaf_features}")


def payload_fields(payload: Any, keys: tuple[str, ...]) -> None:
    """Raise ValueError unless `payload` is a dict with exactly `keys`."""
    if not isinstance(payload, dict):
        raise ValueError(f"payload must be a dict, got {type(payload).__name__}")
    if set(payload) != set(keys):
        missing, unknown = sorted(set(keys) - set(payload)), sorted(set(payload) - set(keys))
        raise ValueError(f"payload has missing keys {missing} and unknown keys {unknown}")


def payload_count(payload: dict[str, Any], name: str) -> int:
    """A positive integer field of a payload."""
    value = payload[name]
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise ValueError(f"payload field {name!r} must be a positive integer, got {value!r}")
    return value


def payload_floats(payload: dict[str, Any], name: str, shape: tuple[int, ...]) -> np.ndarray:
    """A payload list of numbers as a finite float64 array of the given shape."""
    try:
        if holds_non_number(payload[name]):
            raise TypeError("a JSON true, false, null or string is not a number")  # pragma: no mutate (text replaced below)
        array = np.asarray(payload[name], dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"payload field {name!r} must be a list of numbers") from None
    if array.shape != shape or not np.all(np.isfinite(array)):
        raise ValueError(f"payload field {name!r} must be finite numbers of shape {shape}, got shape {array.shape}")
    return array


def holds_non_number(value: Any) -> bool:
    """Whether `value`, or a list nested in it, holds anything but a number: a JSON true or false, null or a
    string (numpy would read `true` as 1 and `"2"` as 2); a numeric numpy array counts as numbers."""
    if isinstance(value, list):
        return any(holds_non_number(item) for item in value)
    if isinstance(value, np.ndarray):
        return value.dtype.kind not in "iuf"
    return isinstance(value, bool) or not isinstance(value, (int, float))


def payload_names(payload: dict[str, Any], name: str, count: int) -> list[str] | None:
    """A payload field holding None or a list of `count` strings."""
    names = payload[name]
    if names is None:
        return None
    if not isinstance(names, list) or len(names) != count or not all(isinstance(n, str) for n in names):
        raise ValueError(f"payload field {name!r} must be null or a list of {count} strings")
    return names
