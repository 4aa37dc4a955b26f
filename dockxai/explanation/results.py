"""What an explanation of one decision holds: the path, the leaf's terms, importances, Shapley values.

Every number is in raw units (metres, m/s, radians as `dockxai.STATE_COLUMNS` gives them; actions
normalized to [-1, 1]). Each result is a frozen dataclass with `to_dict()`, a plain JSON-able
dict (NaN becomes None) for `dockxai explain --json`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

STATE_UNITS: dict[str, str] = {
    "x_tilde": "m", "y_tilde": "m", "l": "", "u": "m/s", "v": "m/s", "r": "rad/s",
    "d_obs": "m", "psi_tilde_obs": "rad", "psi_tilde": "rad",
}
"""Unit of each state (`l` is a flag: 1 where the hull touches land)."""


def unit_of(feature: str) -> str:
    """The unit of a state by name; "" for a flag or an unknown feature."""
    return STATE_UNITS.get(feature, "")


def json_number(value: float | None) -> float | None:
    """A float for JSON: None for None and NaN (JSON has no NaN), infinities kept out too."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


@runtime_checkable
class PathStep(Protocol):
    """One decision on the way from the root to the leaf."""

    node: int
    went_left: bool
    next_node: int

    def to_dict(self) -> dict[str, Any]: ...


@dataclass(frozen=True)
class AxisSplit:
    """A univariate split on the path: the state goes left when `value <= threshold` (raw units)."""

    node: int
    feature: str
    threshold: float
    value: float
    went_left: bool
    next_node: int
    n_samples: int | None = None
    """Training samples that reached the node (None if the model does not keep counts)."""

    kind: ClassVar[str] = "axis"

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind, "node": self.node, "feature": self.feature, "unit": unit_of(self.feature),
            "threshold": json_number(self.threshold), "value": json_number(self.value),
            "went_left": self.went_left, "next_node": self.next_node, "n_samples": self.n_samples,
        }


@dataclass(frozen=True)
class HyperplaneSplit:
    """A hyperplane split on the path: left when `weights . x < offset`, x the raw state.

    `weights` has unit length over the raw features (as the model's `raw_splits()` gives it),
    `projection` is `weights . x` at the state. `distance` is the signed distance of the state
    from the hyperplane in the model's own min-max scaled units, `h = a . x_scaled - b`: the
    quantity whose absolute value the leaf's hinge terms multiply (negative: left).
    """

    node: int
    feature_names: tuple[str, ...]
    weights: tuple[float, ...]
    offset: float
    projection: float
    distance: float
    went_left: bool
    next_node: int

    kind: ClassVar[str] = "hyperplane"

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind, "node": self.node,
            "weights": {name: json_number(w) for name, w in zip(self.feature_names, self.weights)},
            "offset": json_number(self.offset), "projection": json_number(self.projection),
            "distance": json_number(self.distance), "went_left": self.went_left, "next_node": self.next_node,
        }


@dataclass(frozen=True)
class Term:
    """One additive term of the leaf's formula: `value = coefficient * factor`.

    In a linear leaf the factor is the state's value of `feature` (raw units) and the value is
    that feature's contribution. In an NNRT leaf the factor is a product of hinges |h_l|, in a
    formula the value of the subexpression `label` (its coefficient the constant that multiplies
    it, or +-1), and `feature` is None.
    """

    label: str
    coefficient: float
    factor: float
    value: float
    feature: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"label": self.label, "feature": self.feature, "coefficient": json_number(self.coefficient),
                "factor": json_number(self.factor), "value": json_number(self.value)}


@dataclass(frozen=True)
class LeafModel:
    """The model that answers at the state: `intercept + sum of the terms' values` is the prediction.

    `form` is "linear" (LMT, ORT), "hinge" (NNRT's eq. 2.33), "formula" (a closed-form
    expression of symbolic regression: its constant and the terms of its top-level sum) or
    whatever a plugged-in model calls its formula; `node` is the leaf's node id (None for a model
    without leaves).
    """

    form: str
    intercept: float
    terms: tuple[Term, ...]
    node: int | None = None
    n_samples: int | None = None
    formula: str | None = None
    """The whole formula as readable text (constants to 4 significant digits) for a model that is
    one formula; None for a tree, whose leaf the intercept and terms describe."""

    @property
    def total(self) -> float:
        """Intercept plus every term's value, summed without rounding loss (math.fsum)."""
        return math.fsum([self.intercept, *(term.value for term in self.terms)])

    def to_dict(self) -> dict[str, Any]:
        return {"form": self.form, "node": self.node, "n_samples": self.n_samples, "formula": self.formula,
                "intercept": json_number(self.intercept), "terms": [term.to_dict() for term in self.terms],
                "total": json_number(self.total)}


@dataclass(frozen=True)
class ShapleyAttribution:
    """Exact interventional Shapley values of the prediction at the state against a background.

    `values[j]` is feature j's share; they sum to `prediction - base_value`, with `base_value`
    the mean prediction over the `n_background` background states.
    """

    values: tuple[float, ...]
    base_value: float
    prediction: float
    n_background: int

    def to_dict(self, feature_names: tuple[str, ...]) -> dict[str, Any]:
        return {"values": {name: json_number(v) for name, v in zip(feature_names, self.values)},
                "base_value": json_number(self.base_value), "prediction": json_number(self.prediction),
                "n_background": self.n_background}


@dataclass(frozen=True)
class ActionExplanation:
    """Why the model gives this action at this state, and how it compares with the agent.

    `prediction` is the model's output; `applied` is that output clipped to `bounds` (an ORT's
    training targets, if it clips to them) and to [-1, 1]: the action a controller driven by the
    model applies. `importance` is thesis eq. 2.29,
    `I_f = a_f x_f / sum_j |a_j x_j|`, with `a` as `importance_basis` says (the leaf's raw-unit
    coefficients for a linear leaf, the leaf formula's gradient for a nonlinear one); None where
    the model gives no gradient, NaN entries where every `a_j x_j` is zero.
    """

    action: str
    model: str
    kind: str
    feature_names: tuple[str, ...]
    state: tuple[float, ...]
    prediction: float
    path: tuple[PathStep, ...]
    leaf: LeafModel
    importance: tuple[float, ...] | None
    importance_basis: str
    shapley: ShapleyAttribution | None = None
    agent_action: float | None = None
    bounds: tuple[float, float] | None = None

    @property
    def applied(self) -> float:
        """The model's action as a controller applies it: clipped to `bounds` and to [-1, 1]."""
        low, high = (-1.0, 1.0) if self.bounds is None else (max(-1.0, self.bounds[0]), min(1.0, self.bounds[1]))
        return float(np.clip(self.prediction, low, high))

    @property
    def difference(self) -> float | None:
        """Applied model action minus the agent's action (None without an agent)."""
        return None if self.agent_action is None else self.applied - self.agent_action

    def to_dict(self) -> dict[str, Any]:
        names = self.feature_names
        return {
            "action": self.action, "model": self.model, "kind": self.kind,
            "state": {name: json_number(v) for name, v in zip(names, self.state)},
            "units": {name: unit_of(name) for name in names},
            "prediction": json_number(self.prediction), "applied": json_number(self.applied),
            "agent_action": json_number(self.agent_action), "difference": json_number(self.difference),
            "path": [step.to_dict() for step in self.path],
            "leaf": self.leaf.to_dict(),
            "importance": (None if self.importance is None
                           else {n: json_number(v) for n, v in zip(names, self.importance)}),
            "importance_basis": self.importance_basis,
            "shapley": None if self.shapley is None else self.shapley.to_dict(names),
        }


@dataclass(frozen=True)
class StateExplanation:
    """One model explained at one state, for every action it drives."""

    model: str
    kind: str
    feature_names: tuple[str, ...]
    state: tuple[float, ...]
    actions: tuple[ActionExplanation, ...]

    def action(self, name: str) -> ActionExplanation:
        """The explanation of one action by name."""
        for explanation in self.actions:
            if explanation.action == name:
                return explanation
        raise KeyError(f"{self.model} does not drive action {name!r}; it drives "
                       f"{', '.join(a.action for a in self.actions)}")

    def to_dict(self) -> dict[str, Any]:
        return {
            "model": self.model, "kind": self.kind,
            "state": {name: json_number(v) for name, v in zip(self.feature_names, self.state)},
            "units": {name: unit_of(name) for name in self.feature_names},
            "actions": [explanation.to_dict() for explanation in self.actions],
        }
