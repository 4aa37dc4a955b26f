"""The payloads of the axis-aligned tree files (`lmt`, `ort`), read without the estimators' modules.

An estimator's `from_payload` checks its payload's keys and parameters (scikit-learn's
`_validate_params`), then its fields: `lmt_fields` and `ort_fields` are those field checks, shared
with the estimators. `load_raw_tree` reads a model file into a `RawTreeModel` (its tree in raw
units, its names and its clip: what explaining one decision reads) without importing scikit-learn
or numba, which take seconds to load for a command that answers in well under one: the file is
checked as `load_model` checks it (the same document checks, the same field checks, and the
parameters against `PARAMETERS`, plain checks at least as strict as the estimators' constraints).
A file they do not vouch for goes through `load_model`, which refuses it with the reason.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from numbers import Real
from typing import Any

import numpy as np

from dockxai.trees.export import (
    check_leaf_features,
    holds_non_number,
    load_model,
    payload_count,
    payload_fields,
    payload_floats,
    payload_names,
    read_model_document,
)
from dockxai.trees.kinds import MODEL_KINDS, ModelKind
from dockxai.trees.structure import TreeArrays, unstandardize_inputs

LMT_PAYLOAD_KEYS = ("params", "n_features_in", "feature_names_in", "n_outputs", "output_names", "input_mean",
                    "input_scale", "tree")
ORT_PAYLOAD_KEYS = ("params", "n_features_in", "feature_names_in", "n_outputs", "output_names", "cp", "objective", "tree")
ORT_BOUNDS_KEY = "output_bounds"
"""Payload key of an ORT's `output_bounds_`; files written before it existed lack it and predict unbounded."""


def lmt_fields(payload: dict[str, Any]) -> dict[str, Any]:
    """The fitted fields of an LMT payload whose keys and parameters are checked: n_features,
    feature_names, n_outputs, output_names, input_mean, input_scale, tree (in z units). ValueError
    if one is malformed."""
    n_features = payload_count(payload, "n_features_in")
    n_outputs = payload_count(payload, "n_outputs")
    feature_names = payload_names(payload, "feature_names_in", n_features)
    scale = payload_floats(payload, "input_scale", (n_features,))
    if np.any(scale <= 0):
        raise ValueError("payload field 'input_scale' must be positive")
    tree = TreeArrays.from_dict(payload["tree"])
    if (tree.n_features, tree.n_outputs) != (n_features, n_outputs):
        raise ValueError(f"tree reads {tree.n_features} features into {tree.n_outputs} outputs, "
                         f"payload says {n_features} into {n_outputs}")
    check_leaf_features(tree, payload["params"].get("max_leaf_features"))
    return {"n_features": n_features, "feature_names": feature_names, "n_outputs": n_outputs,
            "output_names": payload_names(payload, "output_names", n_outputs),
            "input_mean": payload_floats(payload, "input_mean", (n_features,)), "input_scale": scale, "tree": tree}


def ort_fields(payload: dict[str, Any], bound_predictions: bool) -> dict[str, Any]:
    """The fitted fields of an ORT payload whose keys and parameters are checked: n_features,
    feature_names, cp, objective, tree (raw units), output_names, bounds (None when unbounded).
    ValueError if one is malformed."""
    n_features = payload_count(payload, "n_features_in")
    if payload_count(payload, "n_outputs") != 1:
        raise ValueError("payload field 'n_outputs' must be 1: an ORT predicts one output")
    feature_names = payload_names(payload, "feature_names_in", n_features)
    for name in ("cp", "objective"):
        value = payload[name]
        if not isinstance(value, Real) or isinstance(value, bool) or not math.isfinite(value):
            raise ValueError(f"payload field {name!r} must be a finite number, got {value!r}")
    tree = TreeArrays.from_dict(payload["tree"])
    if (tree.n_features, tree.n_outputs) != (n_features, 1):
        raise ValueError(f"tree reads {tree.n_features} features into {tree.n_outputs} outputs, "
                         f"payload says {n_features} into 1")
    check_leaf_features(tree, payload["params"].get("max_leaf_features"))
    return {"n_features": n_features, "feature_names": feature_names, "cp": float(payload["cp"]),
            "objective": float(payload["objective"]), "tree": tree,
            "output_names": payload_names(payload, "output_names", 1),
            "bounds": ort_bounds(payload.get(ORT_BOUNDS_KEY), bound_predictions)}


def ort_bounds(value: Any, bound_predictions: bool) -> np.ndarray | None:
    """An ORT's `output_bounds_` from its payload field: two finite increasing numbers, or None when unbounded."""
    if value is None and not bound_predictions:
        return None
    try:
        bounds = np.empty(0) if holds_non_number(value) else np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        bounds = np.empty(0)
    if not bound_predictions or bounds.shape != (2,) or not np.all(np.isfinite(bounds)) or bounds[0] > bounds[1]:
        raise ValueError(f"payload field {ORT_BOUNDS_KEY!r} must be [least, greatest] finite targets when "
                         f"bound_predictions is true, else null; got {value!r}")
    return bounds


# ---------------------------------------------------------------------------------------------
# Parameters, checked without scikit-learn

Check = Callable[[Any], bool]


def _integer(low: int | None = None, high: int | None = None, *, none: bool = False) -> Check:
    """An int (not a bool) in [low, high] (None: unbounded), or None where `none`."""
    return lambda v: (none and v is None) or (type(v) is int and (low is None or v >= low)
                                              and (high is None or v <= high))


def _real(low: float, high: float | None = None, *, closed: str = "left") -> Check:
    """A finite int or float (not a bool) in the interval from `low` to `high` (None: unbounded),
    closed as scikit-learn's `Interval` says (`left`, `right`, `both`, `neither`)."""
    def check(v: Any) -> bool:
        if type(v) not in (int, float) or not math.isfinite(v):
            return False
        above = v >= low if closed in ("left", "both") else v > low
        below = high is None or (v <= high if closed in ("right", "both") else v < high)
        return above and below
    return check


def _auto_or(check: Check) -> Check:
    return lambda v: v == "auto" if isinstance(v, str) else check(v)


def _boolean(v: Any) -> bool:
    return type(v) is bool


_SEED = _integer(0, 2**32 - 1, none=True)
"""scikit-learn's `random_state`: a seed in [0, 2^32 - 1] or None (a file never holds a generator)."""

PARAMETERS: dict[str, dict[str, Check]] = {
    "lmt": {
        "max_leaves": _integer(1), "min_samples_leaf": _integer(1), "n_thresholds": _integer(1, none=True),
        "max_bins": _integer(2, 4096), "max_depth": _integer(0, none=True), "ridge": _real(0, closed="neither"),
        "standardize": _boolean, "random_state": _SEED, "max_leaf_features": _integer(0, none=True),
    },
    "ort": {
        "max_depth": _integer(1, 30), "min_samples_leaf": _integer(1), "cp": _auto_or(_real(0)),
        "regression_lambda": _real(0), "n_restarts": _integer(1), "max_bins": _integer(2, 255),
        "exact_depth": _auto_or(_integer(0, 2)), "refine_thresholds": _boolean, "bound_predictions": _boolean,
        "validation_fraction": _real(0, 1, closed="neither"), "random_state": _SEED, "n_jobs": _integer(none=True),
        "max_leaf_features": _integer(0, none=True), "warm_start": _boolean,
    },
}
"""Per file kind, each parameter of its estimator and a check at least as strict as the estimator's
constraint (tests/test_explain_fast.py: every value they accept, scikit-learn accepts)."""

ADDED_PARAMETERS = ("max_leaf_features", "warm_start")
"""Parameters added after files were first written: a file may lack them (they take their defaults,
as `payload_estimator`'s `added_params` says)."""

ESTIMATORS = {"lmt": ModelKind("lmt", "dockxai.trees.lmt", "LinearModelTreeRegressor"),
              "ort": ModelKind("ort", "dockxai.trees.ort", "OptimalTreeRegressor")}
"""The registrations `PARAMETERS` describes; a kind registered otherwise is read by `load_model`."""


def plain_parameters_valid(kind: str, params: Any) -> bool:
    """True when `params` holds exactly the parameters of `kind`'s estimator, each passing its check."""
    checks = PARAMETERS[kind]
    return (isinstance(params, dict) and set(checks) - set(ADDED_PARAMETERS) <= set(params) <= set(checks)
            and all(checks[k](v) for k, v in params.items()))


# ---------------------------------------------------------------------------------------------
# The raw-unit tree of a file


class RawTreeModel:
    """A fitted LMT or ORT as its file holds it: the tree in raw units, the names of its inputs
    and outputs and the clip of its predictions, with the attributes of the estimator that the
    model library and the explainer read (`n_features_in_`, `feature_names_in_`, `n_outputs_`,
    `output_names_`, `output_bounds_`, `raw_tree()`, `explainable()`). It does not predict as the
    estimator does (no input checks); explain with it."""

    def __init__(self, kind: str, tree: TreeArrays, *, feature_names: list[str] | None,
                 output_names: list[str] | None, bounds: np.ndarray | None = None) -> None:
        self.model_kind = kind
        self.tree = tree
        self.n_features_in_ = tree.n_features
        self.n_outputs_ = tree.n_outputs
        if feature_names is not None:
            self.feature_names_in_ = np.asarray(feature_names, dtype=object)
        self.output_names_ = output_names
        if kind == "ort":
            self.output_bounds_ = bounds

    def raw_tree(self) -> TreeArrays:
        """The tree in raw input units."""
        return self.tree

    def explainable(self, *, action: str | None = None, kind: str | None = None):
        """This tree as `dockxai.explanation.ExplainableModel`, predicting in numpy (no numba to load)."""
        from dockxai.trees.explain import LinearLeafTree

        return LinearLeafTree(self, action=action, kind=kind, compiled=False)


def load_raw_tree(path: str | os.PathLike) -> Any:
    """The model file `path` as a `RawTreeModel` when it is an LMT or ORT file that passes every
    check of `load_model`; any other file through `load_model` (its estimator, or its ValueError)."""
    document = read_model_document(path)
    model = None
    kind = document["kind"]
    if kind in ESTIMATORS and MODEL_KINDS.get(kind) == ESTIMATORS[kind]:
        try:
            model = _raw_tree_model(kind, document["payload"])
        except Exception:  # a malformed payload fails in many ways; load_model names the problem
            model = None
    return model if model is not None else load_model(path)


def _raw_tree_model(kind: str, payload: dict[str, Any]) -> RawTreeModel | None:
    if kind == "lmt":
        payload_fields(payload, LMT_PAYLOAD_KEYS)
        if not plain_parameters_valid(kind, payload["params"]):
            return None
        fields = lmt_fields(payload)
        tree = unstandardize_inputs(fields["tree"], fields["input_mean"], fields["input_scale"])
        return RawTreeModel(kind, tree, feature_names=fields["feature_names"], output_names=fields["output_names"])
    bounded = ORT_BOUNDS_KEY in payload
    payload_fields(payload, (*ORT_PAYLOAD_KEYS, ORT_BOUNDS_KEY) if bounded else ORT_PAYLOAD_KEYS)
    if not plain_parameters_valid(kind, payload["params"]):
        return None
    fields = ort_fields(payload, bound_predictions=bounded and payload["params"]["bound_predictions"])
    return RawTreeModel(kind, fields["tree"], feature_names=fields["feature_names"],
                        output_names=fields["output_names"], bounds=fields["bounds"])
