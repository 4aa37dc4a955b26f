"""Symbolic regression: closed-form expressions of the agent's actions, fitted by an engine.

`Expression` is the model (a tree in a small, closed operator set with its own evaluator, printer,
parser and strict JSON); `SymbolicRegressor` fits a Pareto front of them with the Operon engine;
`save_expression` and `load_expression` keep one as a checksummed model file of kind "sr".
Loading and evaluating an expression needs neither the engine nor scikit-learn.
"""

from importlib import import_module
from typing import Any

from dockxai.symbolic.expression import MAX_NODES, OPERATORS, STATE_UNITS, Expression, parse_infix
from dockxai.symbolic.persistence import load_expression, read_document, save_expression
from dockxai.symbolic.simplify import simplify

_REGRESSOR = ("SymbolicRegressor", "DEFAULT_OPERATORS", "front_scores", "regression_scores")

__all__ = [
    "MAX_NODES", "OPERATORS", "STATE_UNITS", "Expression", "parse_infix", "simplify",
    "save_expression", "load_expression", "read_document", *_REGRESSOR,
]


def __getattr__(name: str) -> Any:
    if name in _REGRESSOR:
        return getattr(import_module("dockxai.symbolic.regressor"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
