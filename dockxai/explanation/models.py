"""Fitted models seen through one small interface: predict, and the local model at one state.

`ExplainableModel` is the protocol the explainer reads. Adapters wrap the tree learners without
importing them (they are recognised by `model_kind` and duck typing):

- `LinearLeafTree` for trees with univariate splits and linear leaves (LMT, ORT, and DAgger
  trees, which are ORTs or LMTs), read from the tree in raw units;
- `HingeTree` for NNRT: hyperplane splits and eq. 2.33's hinge-product leaves;
- `Formula` for a closed-form expression of symbolic regression (`dockxai.symbolic.Expression`,
  kind `sr`): no splits, the terms of its top-level sum, and its exact gradient.

Another model family plugs in either by implementing `ExplainableModel` itself or by
`register_explainer(kind, factory)`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
import pandas as pd

from dockxai import ACTION_COLUMNS, STATE_COLUMNS
from dockxai.explanation.results import (
    AxisSplit,
    HyperplaneSplit,
    LeafModel,
    PathStep,
    Term,
)
from dockxai.symbolic.expression import FUNCTIONS
from dockxai.trees.structure import LEAF, TreeArrays


@dataclass(frozen=True)
class LocalModel:
    """What a model does at one state for one output.

    `path`: the decisions from the root to the leaf (empty for a model without splits).
    `leaf`: the formula that answers there, split into additive terms.
    `gradient`: d prediction / d state (raw units) at the state, or None if the model has none;
    for a linear leaf it is the leaf's coefficients. `importance_basis` names it for readers.
    """

    path: tuple[PathStep, ...]
    leaf: LeafModel
    gradient: np.ndarray | None
    importance_basis: str


@runtime_checkable
class ExplainableModel(Protocol):
    """A fitted model that the explainer can read.

    `predict` maps raw states (n, n_features) to the model's outputs (n, n_outputs), unclipped;
    `local_model` gives the path, leaf and gradient at one state (n_features,) for output k.
    """

    kind: str
    feature_names: tuple[str, ...]
    output_names: tuple[str, ...]

    def predict(self, states: np.ndarray) -> np.ndarray: ...

    def local_model(self, state: np.ndarray, output: int) -> LocalModel: ...


def raw_tree(estimator: Any) -> TreeArrays:
    """The estimator's tree in raw input units: `raw_tree()`, else the older `raw_tree_`
    (a method or an attribute)."""
    for name in ("raw_tree", "raw_tree_"):
        found = getattr(estimator, name, None)
        if found is None:
            continue
        tree = found() if callable(found) else found
        if isinstance(tree, TreeArrays):
            return tree
    raise TypeError(f"{type(estimator).__name__} has no raw_tree() giving TreeArrays; "
                    "it is not a tree with univariate splits")


def raw_splits(estimator: Any) -> tuple[np.ndarray, np.ndarray]:
    """(weights (K, d), offsets (K,)) of an NNRT's hyperplanes in raw units: `raw_splits()`,
    else the older `raw_splits_()`."""
    for name in ("raw_splits", "raw_splits_"):
        found = getattr(estimator, name, None)
        if callable(found):
            weights, offsets = found()
            return np.asarray(weights, dtype=np.float64), np.asarray(offsets, dtype=np.float64)
    raise TypeError(f"{type(estimator).__name__} has no raw_splits(); it is not an NNRT")


def _feature_names(estimator: Any, n_features: int) -> tuple[str, ...]:
    names = getattr(estimator, "feature_names_in_", None)
    if names is not None:
        return tuple(str(name) for name in names)
    if n_features == len(STATE_COLUMNS):
        return STATE_COLUMNS
    return tuple(f"x{j}" for j in range(n_features))


def _output_names(estimator: Any, n_outputs: int, action: str | None) -> tuple[str, ...]:
    stored = getattr(estimator, "output_names_", None)
    if stored is not None and len(stored) == n_outputs:
        names = tuple(str(name) for name in stored)
    elif n_outputs == len(ACTION_COLUMNS):
        names = ACTION_COLUMNS
    elif n_outputs == 1 and action is not None:
        names = (action,)
    else:
        raise ValueError(f"{type(estimator).__name__} predicts {n_outputs} unnamed output(s); "
                         "pass action= to name the action it drives")
    if n_outputs == 1 and action is not None and names != (action,):
        raise ValueError(f"the model was fitted on {names[0]!r}, not {action!r}; pass the action it drives")
    return names


class LinearLeafTree:
    """A tree with univariate splits and a linear model per leaf (LMT, ORT, DAgger), in raw units.

    Predictions are the raw-unit tree's, as a controller driven by the model computes them.
    """

    def __init__(self, estimator: Any, *, action: str | None = None, kind: str | None = None) -> None:
        self.estimator = estimator
        self.tree = raw_tree(estimator)
        self.kind = kind or str(getattr(estimator, "model_kind", "tree"))
        self.feature_names = _feature_names(estimator, self.tree.n_features)
        self.output_names = _output_names(estimator, self.tree.n_outputs, action)

    def predict(self, states: np.ndarray) -> np.ndarray:
        """(n, n_outputs) leaf models at raw states (n, n_features)."""
        return self.tree.predict(states)

    def local_model(self, state: np.ndarray, output: int) -> LocalModel:
        tree, state = self.tree, np.asarray(state, dtype=np.float64)
        path: list[PathStep] = []
        node = 0
        while tree.children_left[node] != LEAF:
            feature = int(tree.feature[node])
            went_left = bool(state[feature] <= tree.threshold[node])  # NaN goes right, as in apply
            child = int(tree.children_left[node] if went_left else tree.children_right[node])
            path.append(AxisSplit(node=node, feature=self.feature_names[feature], threshold=float(tree.threshold[node]),
                                  value=float(state[feature]), went_left=went_left, next_node=child,
                                  n_samples=int(tree.n_node_samples[node])))
            node = child
        coef = tree.coef[node, output]
        terms = tuple(Term(label=name, coefficient=float(c), factor=float(v), value=float(c * v), feature=name)
                      for name, c, v in zip(self.feature_names, coef, state))
        leaf = LeafModel(form="linear", intercept=float(tree.intercept[node, output]), terms=terms, node=node,
                         n_samples=int(tree.n_node_samples[node]))
        return LocalModel(tuple(path), leaf, coef.copy(), "leaf coefficients (raw units)")


class HingeTree:
    """An NNRT: hyperplane splits on min-max scaled states, leaf `g = f_0 + sum_i f_i prod_{l<=i} |h_l|`.

    Nodes are numbered as in the model, in heap order (the children of node k are 2k + 1 and
    2k + 2; leaf p is node 2^D - 1 + p); h_l is the scaled signed distance at the l-th node of the
    path. Predictions are the estimator's own.
    """

    def __init__(self, estimator: Any, *, action: str | None = None, kind: str | None = None) -> None:
        self.estimator = estimator
        self.kind = kind or str(getattr(estimator, "model_kind", "nnrt"))
        self.depth = int(estimator.max_depth)
        # Contiguous copies: a fitted and a reloaded model hold the same numbers in different
        # memory layouts, and matrix products round differently by layout.
        self.input_min = np.ascontiguousarray(estimator.input_min_, dtype=np.float64)
        self.input_range = np.ascontiguousarray(estimator.input_range_, dtype=np.float64)
        self.weights = np.ascontiguousarray(estimator.split_weights_, dtype=np.float64)
        self.offsets = np.ascontiguousarray(estimator.split_offsets_, dtype=np.float64)
        self.leaf_intercept = np.ascontiguousarray(estimator.leaf_intercept_, dtype=np.float64)
        self.leaf_coef = np.ascontiguousarray(estimator.leaf_coef_, dtype=np.float64)
        self.raw_weights, self.raw_offsets = (np.ascontiguousarray(a) for a in raw_splits(estimator))
        self.feature_names = _feature_names(estimator, self.input_min.shape[0])
        self.output_names = _output_names(estimator, 1, action)

    def predict(self, states: np.ndarray) -> np.ndarray:
        """(n, 1) the estimator's predictions at raw states (n, n_features)."""
        states = np.asarray(states, dtype=np.float64)
        names = getattr(self.estimator, "feature_names_in_", None)
        if names is not None:  # the estimator warns about rows without the names it was fitted with
            states = pd.DataFrame(states, columns=list(names))
        return np.asarray(self.estimator.predict(states), dtype=np.float64).reshape(-1, 1)

    def local_model(self, state: np.ndarray, output: int) -> LocalModel:
        if output != 0:
            raise IndexError(f"an NNRT has one output, got output {output}")
        state = np.asarray(state, dtype=np.float64)
        distances = self.weights @ ((state - self.input_min) / self.input_range) - self.offsets
        path: list[PathStep] = []
        nodes: list[int] = []
        node = 0
        for _ in range(self.depth):
            went_left = bool(distances[node] < 0)
            child = 2 * node + 1 + (0 if went_left else 1)
            path.append(HyperplaneSplit(
                node=node, feature_names=self.feature_names, weights=tuple(self.raw_weights[node].tolist()),
                offset=float(self.raw_offsets[node]), projection=float(self.raw_weights[node] @ state),
                distance=float(distances[node]), went_left=went_left, next_node=child))
            nodes.append(node)
            node = child
        leaf = node - (2**self.depth - 1)
        hinge = np.abs(distances[nodes])
        products = np.cumprod(hinge)
        terms = []
        for i in range(self.depth):
            label = " ".join(f"|h{n}|" for n in nodes[: i + 1])
            coefficient = float(self.leaf_coef[leaf, i])
            terms.append(Term(label=label, coefficient=coefficient, factor=float(products[i]),
                              value=coefficient * float(products[i])))
        model = LeafModel(form="hinge", intercept=float(self.leaf_intercept[leaf]), terms=tuple(terms), node=node)
        return LocalModel(tuple(path), model, self._gradient(distances, nodes, leaf),
                          "leaf formula's gradient (raw units)")

    def _gradient(self, distances: np.ndarray, nodes: list[int], leaf: int) -> np.ndarray:
        """d g / d x (raw units) of the leaf's formula at the state, by the product rule.

        d|h_l|/dx = sign(h_l) a_l / range; at h_l = 0 (on a hyperplane) the sign is taken as 0.
        """
        h = distances[nodes]
        slopes = np.sign(h)[:, None] * self.weights[nodes] / self.input_range  # (D, d)
        gradient = np.zeros(self.input_min.shape[0])
        for i in range(self.depth):
            for k in range(i + 1):
                others = math.prod(abs(h[level]) for level in range(i + 1) if level != k)
                gradient += self.leaf_coef[leaf, i] * others * slopes[k]
        return gradient


class Formula:
    """A closed-form expression (`dockxai.symbolic.Expression`) over raw states, one output.

    It has no splits: the 'leaf' is the whole formula, split into the signed terms of its
    top-level sum and difference (`Expression.additive_terms`). A term without variables joins
    the constant; a term `c * g` (or `g * c`) with a constant c gets coefficient +-c and factor g,
    any other term coefficient +-1 and factor its own value, so that every term's value is
    coefficient * factor and the constant plus the values is the formula's value (up to rounding).
    Predictions are the formula's value where it is finite and 0 elsewhere: the neutral action a
    controller applies there (`dockxai.evaluation.models.ActionModel`), before its clip.
    """

    def __init__(self, estimator: Any, *, action: str | None = None, kind: str | None = None) -> None:
        self.expression = estimator
        self.kind = kind or str(getattr(estimator, "model_kind", "sr"))
        self.feature_names = tuple(estimator.feature_names)
        self.output_names = _output_names(estimator, 1, action)
        self._terms = estimator.additive_terms()

    def predict(self, states: np.ndarray) -> np.ndarray:
        """(n, 1) the formula's value at raw states (n, n_features); 0 where it is not finite."""
        values = self.expression.predict(np.asarray(states, dtype=np.float64))
        return np.where(np.isfinite(values), values, 0.0).reshape(-1, 1)

    def local_model(self, state: np.ndarray, output: int) -> LocalModel:
        if output != 0:
            raise IndexError(f"a formula has one output, got output {output}")
        state = np.asarray(state, dtype=np.float64)
        row = state[None, :]
        constants: list[float] = []
        terms: list[Term] = []
        for sign, term in self._terms:
            value = sign * float(term.predict(row)[0])
            if not term.variables_used():
                constants.append(value)
                continue
            coefficient, factor = sign, term
            if term.ops[-1] == "mul":
                right = term.subtree(term.length - 2)
                left = term.subtree(term.length - 2 - right.length)
                if right.ops == ("const",):
                    coefficient, factor = sign * float(right.values[0]), left
                elif left.ops == ("const",):
                    coefficient, factor = sign * float(left.values[0]), right
            label = str(factor) if factor.ops[-1] not in ("add", "sub") else f"({factor})"
            terms.append(Term(label=label, coefficient=coefficient, factor=float(factor.predict(row)[0]), value=value))
        leaf = LeafModel(form="formula", intercept=math.fsum(constants), terms=tuple(terms),
                         formula=str(self.expression))
        return LocalModel((), leaf, formula_gradient(self.expression, state), "formula's gradient (raw units)")


def formula_gradient(expression: Any, state: np.ndarray) -> np.ndarray:
    """d expression / d state (n_features,) at one raw state, exactly, by forward differentiation
    through the postfix nodes (d abs(a) = sign(a) da, so 0 at a = 0; NaN or inf where the formula
    or its derivative is not finite there)."""
    state = np.asarray(state, dtype=np.float64)
    stack: list[tuple[np.float64, np.ndarray]] = []
    with np.errstate(all="ignore"):
        for op, constant, feature in zip(expression.ops, expression.values, expression.features):
            if op == "const":
                stack.append((np.float64(constant), np.zeros(len(state))))
            elif op == "var":
                slope = np.zeros(len(state))
                slope[feature] = 1.0
                stack.append((state[feature], slope))
            elif op in _UNARY_SLOPES:
                a, da = stack.pop()
                stack.append((FUNCTIONS[op](a), _UNARY_SLOPES[op](a) * da))
            else:
                b, db = stack.pop()
                a, da = stack.pop()
                if op == "add":
                    slope = da + db
                elif op == "sub":
                    slope = da - db
                elif op == "mul":
                    slope = da * b + a * db
                else:  # div
                    slope = (da * b - a * db) / (b * b)
                stack.append((FUNCTIONS[op](a, b), slope))
    return stack[0][1]


_UNARY_SLOPES: dict[str, Callable[[np.float64], np.float64]] = {
    "square": lambda a: 2.0 * a, "tanh": lambda a: 1.0 - np.tanh(a) ** 2, "exp": np.exp, "abs": np.sign,
    "sqrt": lambda a: 0.5 / np.sqrt(a),
}
"""d f(a) / d a of each unary operator of `dockxai.symbolic.expression`."""


ExplainerFactory = Callable[..., ExplainableModel]
"""Builds an ExplainableModel from an estimator: factory(estimator, action=..., kind=...)."""

_FACTORIES: dict[str, ExplainerFactory] = {"lmt": LinearLeafTree, "ort": LinearLeafTree, "nnrt": HingeTree,
                                           "sr": Formula}


def register_explainer(kind: str, factory: ExplainerFactory) -> None:
    """Let `as_explainable` wrap estimators whose `model_kind` is `kind` with `factory`."""
    _FACTORIES[kind] = factory


def as_explainable(model: Any, *, action: str | None = None) -> ExplainableModel:
    """The model as an ExplainableModel.

    An ExplainableModel is returned as it is; an estimator is wrapped by the factory registered
    for its `model_kind`, else by shape (a `raw_tree()`: LinearLeafTree; `raw_splits()`:
    HingeTree). `action` names the action of a single-output model fitted on unnamed targets;
    for a multi-output model (the LMT) it keeps only that action.
    """
    if isinstance(model, ExplainableModel):
        explainable = model
    else:
        kind = getattr(model, "model_kind", None)
        if kind in _FACTORIES:
            factory = _FACTORIES[kind]
        elif any(hasattr(model, name) for name in ("raw_tree", "raw_tree_")):
            factory = LinearLeafTree
        elif any(hasattr(model, name) for name in ("raw_splits", "raw_splits_")):
            factory = HingeTree
        else:
            raise TypeError(f"cannot explain a {type(model).__name__}: it is no tree dockxai knows and does not "
                            "implement dockxai.explanation.ExplainableModel; register_explainer() its kind")
        single = action if _n_outputs(model) == 1 else None
        explainable = factory(model, action=single, kind=kind)
    if action is not None and len(explainable.output_names) > 1:
        return _OneOutput(explainable, action)
    return explainable


def _n_outputs(estimator: Any) -> int:
    return int(getattr(estimator, "n_outputs_", 1))


class _OneOutput:
    """One output of a multi-output ExplainableModel, as a model of its own."""

    def __init__(self, inner: ExplainableModel, action: str) -> None:
        if action not in inner.output_names:
            raise ValueError(f"the model drives {', '.join(inner.output_names)}, not {action!r}")
        self.inner = inner
        self.column = inner.output_names.index(action)
        self.kind = inner.kind
        self.feature_names = inner.feature_names
        self.output_names = (action,)

    def predict(self, states: np.ndarray) -> np.ndarray:
        return self.inner.predict(states)[:, [self.column]]

    def local_model(self, state: np.ndarray, output: int) -> LocalModel:
        if output != 0:
            raise IndexError(f"this model has one output, got output {output}")
        return self.inner.local_model(state, self.column)
