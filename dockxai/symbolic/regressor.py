"""`SymbolicRegressor`: a Pareto front of closed-form expressions fitted by the Operon engine.

Operon (`pyoperon`, C++ with Python bindings) runs NSGA-II genetic programming on two objectives,
R^2 after linear scaling and tree length, and tunes each tree's constants by Levenberg-Marquardt.
Its final non-dominated front is translated node for node into our `Expression` (a weighted
variable `w x` becomes `w * x`, the linear scaling becomes explicit `offset + scale * (...)`),
simplified (`dockxai.symbolic.simplify`), evaluated by our own evaluator, and reduced to the best
expression at each length. Nothing of the engine is kept in the fitted estimator but numbers.
"""

from __future__ import annotations

import importlib.metadata
import math
import warnings
from numbers import Integral, Real
from typing import Any

import numpy as np
import pandas as pd
from sklearn.base import BaseEstimator, RegressorMixin, _fit_context
from sklearn.utils import check_random_state
from sklearn.utils._param_validation import Interval
from sklearn.utils.validation import check_is_fitted, validate_data

from dockxai.symbolic.expression import MAX_NODES, OPERATORS, Expression, check_feature_names
from dockxai.symbolic.simplify import simplify as simplify_expression

ENGINE = "pyoperon"

DEFAULT_OPERATORS = ("add", "sub", "mul", "div", "tanh", "exp", "abs", "sqrt")
"""The operators searched by default: arithmetic and the smooth functions a tanh network suggests."""

# Our operator name -> the engine's symbol and node type name.
_ENGINE_SYMBOLS = {name: name for name in OPERATORS}
_ENGINE_NODES = {"Add": "add", "Sub": "sub", "Mul": "mul", "Div": "div", "Square": "square",
                 "Tanh": "tanh", "Exp": "exp", "Abs": "abs", "Sqrt": "sqrt"}


class SymbolicRegressor(RegressorMixin, BaseEstimator):
    """Symbolic regression of one output: the best closed-form expression at each length.

    Parameters
    ----------
    operators : tuple of str, default=DEFAULT_OPERATORS
        Operators the engine may use, from `dockxai.symbolic.OPERATORS` (add, sub, mul, div,
        square, tanh, exp, abs, sqrt); constants and variables are always allowed.
    max_length : int, default=30
        Longest expression kept, in nodes of our tree (constants, variables, operators). The
        engine's own trees are bounded by the same number; they count a weighted variable as one
        node, so members longer than this after translation and simplification are dropped.
    max_depth : int, default=10
        Deepest tree the engine builds.
    population_size : int, default=500
        Trees in the engine's population.
    generations : int, default=1000
        Most generations; the run usually ends earlier, at `max_evaluations`.
    max_evaluations : int, default=100_000
        The engine's budget of evaluations (of a tree on the training rows, constant tuning
        included): the number that fixes the run time, in proportion to the rows.
    optimizer_iterations : int, default=3
        Levenberg-Marquardt iterations on each new tree's constants.
    max_samples : int or None, default=10_000
        Training rows the engine searches on: a seeded random subset when there are more (None:
        all). Its time per evaluation grows with the rows; the front is still chosen and scored on
        every training row.
    best_tolerance : float, default=0.001
        `best_` is the shortest front member whose validation R^2 (training R^2 without
        validation data) lies within this of the front's highest.
    simplify : bool, default=True
        Fold the engine's redundant constants (`dockxai.symbolic.simplify`) before judging lengths.
    n_threads : int, default=1
        Engine threads. Only one thread gives the same front for the same seed.
    random_state : int, RandomState or None, default=None
        Seed of the engine; an int is handed over as it is (and recorded in `engine_`).

    Attributes
    ----------
    front_ : list of Expression
        The Pareto front by increasing length: each member is the best found at its length by
        training MSE, and strictly better than every shorter member.
    front_metrics_ : pandas.DataFrame
        One row per member: length, depth, infix, train_mae, train_mse, train_r2 and, when
        validation data was given, validation_mae, validation_mse, validation_r2 (else NaN).
    best_index_ : int
        Index into `front_` chosen by the rule of `best_tolerance`.
    best_ : Expression
        `front_[best_index_]`; `predict` uses it.
    engine_ : dict
        Provenance: engine name, version and build, seed, rows searched, generations and
        evaluations used, and the engine parameters.
    n_features_in_, feature_names_in_
        As in scikit-learn. Without a DataFrame the expression's variables are named x0, x1, ...
    """

    _parameter_constraints: dict = {
        "operators": [list, tuple],
        "max_length": [Interval(Integral, 3, MAX_NODES, closed="both")],
        "max_depth": [Interval(Integral, 1, 100, closed="both")],
        "population_size": [Interval(Integral, 2, None, closed="left")],
        "generations": [Interval(Integral, 1, None, closed="left")],
        "max_evaluations": [Interval(Integral, 1, None, closed="left")],
        "optimizer_iterations": [Interval(Integral, 0, None, closed="left")],
        "max_samples": [Interval(Integral, 2, None, closed="left"), None],
        "best_tolerance": [Interval(Real, 0, None, closed="left")],
        "simplify": ["boolean"],
        "n_threads": [Interval(Integral, 1, None, closed="left")],
        "random_state": ["random_state"],
    }

    def __init__(
        self,
        *,
        operators: tuple[str, ...] = DEFAULT_OPERATORS,
        max_length: int = 30,
        max_depth: int = 10,
        population_size: int = 500,
        generations: int = 1000,
        max_evaluations: int = 100_000,
        optimizer_iterations: int = 3,
        max_samples: int | None = 10_000,
        best_tolerance: float = 0.001,
        simplify: bool = True,
        n_threads: int = 1,
        random_state: int | np.random.RandomState | None = None,
    ):
        self.operators = operators
        self.max_length = max_length
        self.max_depth = max_depth
        self.population_size = population_size
        self.generations = generations
        self.max_evaluations = max_evaluations
        self.optimizer_iterations = optimizer_iterations
        self.max_samples = max_samples
        self.best_tolerance = best_tolerance
        self.simplify = simplify
        self.n_threads = n_threads
        self.random_state = random_state

    @_fit_context(prefer_skip_nested_validation=True)
    def fit(self, X: Any, y: Any, X_val: Any = None, y_val: Any = None) -> SymbolicRegressor:
        """Fit on raw features X (n, p) and target y (n,); X_val, y_val score the front and pick `best_`."""
        unknown = [name for name in self.operators if name not in OPERATORS]
        if unknown or not self.operators:
            raise ValueError(f"operators must be a non-empty subset of {', '.join(OPERATORS)}; "
                             f"unknown: {', '.join(map(str, unknown)) or 'none given'}")
        X, y = validate_data(self, X, y, y_numeric=True, dtype=np.float64, ensure_min_samples=2)
        if (X_val is None) != (y_val is None):
            raise ValueError("pass both X_val and y_val, or neither")
        validation = None
        if X_val is not None:
            validation = validate_data(self, X_val, y_val, y_numeric=True, dtype=np.float64, reset=False)
        names = tuple(str(name) for name in getattr(self, "feature_names_in_", [f"x{i}" for i in range(X.shape[1])]))
        check_feature_names(names)  # before the search, not after
        seed = self._seed()
        engine = self._engine(seed)
        rows = np.arange(X.shape[0])
        if self.max_samples is not None and self.max_samples < X.shape[0]:
            rows = np.sort(np.random.default_rng(seed).choice(X.shape[0], self.max_samples, replace=False))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "model contains no variables" for constants
            # Fresh writable C arrays (fancy indexing copies): the engine's bindings refuse read-only views.
            engine.fit(X[rows], y[rows])
        columns = {variable_hash: column for column, variable_hash in enumerate(engine.variables_)}
        candidates = []
        for member in engine.pareto_front_:
            expression = expression_from_operon(member["tree"], columns, names)
            if self.simplify:
                expression = simplify_expression(expression)
            candidates.append(expression)
        self.front_ = pareto_front(candidates, X, y, self.max_length)
        if not self.front_:
            raise ValueError(f"the engine found no finite expression of at most {self.max_length} nodes; "
                             "raise max_length or max_evaluations")
        self.front_metrics_ = self._metrics(X, y, validation)
        column = "validation_r2" if validation is not None else "train_r2"
        self.best_index_ = choose_best(self.front_metrics_[column].to_numpy(), self.best_tolerance)
        self.best_ = self.front_[self.best_index_]
        self.engine_ = self._provenance(engine, seed)
        self.engine_["rows"] = int(rows.size)
        return self

    def predict(self, X: Any) -> np.ndarray:
        """(n,) value of `best_` at each row of X (raw units)."""
        check_is_fitted(self, "best_")
        X = validate_data(self, X, dtype=np.float64, reset=False)
        return self.best_.predict(X)

    def expression_at(self, length: int) -> Expression:
        """The front member of at most `length` nodes with the lowest training error (the longest)."""
        check_is_fitted(self, "front_")
        fitting = [expression for expression in self.front_ if expression.length <= length]
        if not fitting:
            have = ", ".join(str(expression.length) for expression in self.front_)
            raise ValueError(f"no front member has at most {length} nodes; lengths on the front: {have}")
        return fitting[-1]

    def _seed(self) -> int:
        if isinstance(self.random_state, Integral) and not isinstance(self.random_state, bool):
            return int(self.random_state)
        return int(check_random_state(self.random_state).randint(np.iinfo(np.int32).max))

    def _engine(self, seed: int) -> Any:
        from pyoperon.sklearn import SymbolicRegressor as OperonRegressor

        return OperonRegressor(
            allowed_symbols=",".join([*(_ENGINE_SYMBOLS[name] for name in self.operators), "constant", "variable"]),
            objectives=["r2", "length"],
            max_length=self.max_length,
            max_depth=self.max_depth,
            population_size=self.population_size,
            generations=self.generations,
            max_evaluations=self.max_evaluations,
            optimizer_iterations=self.optimizer_iterations,
            n_threads=self.n_threads,
            random_state=seed,
        )

    def _metrics(self, X: np.ndarray, y: np.ndarray, validation: tuple[np.ndarray, np.ndarray] | None) -> pd.DataFrame:
        table = front_scores(self.front_, X, y, prefix="train_")
        if validation is not None:
            scores = front_scores(self.front_, *validation, prefix="validation_")
        else:
            scores = pd.DataFrame(np.nan, index=table.index, columns=["validation_mae", "validation_mse", "validation_r2"])
        return pd.concat([table, scores.drop(columns=["length", "depth", "infix"], errors="ignore")], axis=1)

    def _provenance(self, engine: Any, seed: int) -> dict[str, Any]:
        import pyoperon

        return {
            "name": ENGINE,
            "version": importlib.metadata.version(ENGINE),
            "build": str(pyoperon.Version()).strip().splitlines()[0],
            "seed": seed,
            "generations": int(engine.stats_["generations"]),
            "residual_evaluations": int(engine.stats_["residual_evaluations"]),
            "jacobian_evaluations": int(engine.stats_["jacobian_evaluations"]),
            "parameters": {key: value for key, value in engine.get_params().items()
                           if isinstance(value, (str, int, float, bool, type(None), list))},
        }


def expression_from_operon(tree: Any, columns: dict[int, int], feature_names: tuple[str, ...]) -> Expression:
    """Our Expression of an Operon tree, node for node.

    Operon keeps a tree in postfix order with the FIRST argument of node i at i - 1 (the next at
    i - 1 - (length of the first + 1), ...), i.e. the arguments in reverse; a variable node
    carries a weight and means `weight * x`. `columns` maps a variable's hash to its column.
    """
    nodes = list(tree.Nodes)
    out: list[tuple[Any, ...]] = []
    pending = [(len(nodes) - 1, False)]
    while pending:
        index, expanded = pending.pop()
        node = nodes[index]
        kind = str(node.Type).split(".")[-1]
        if node.Arity == 0 or expanded:
            out.extend(_operon_node(node, kind, columns, feature_names))
            continue
        arguments, at = [], index - 1
        for _ in range(node.Arity):
            arguments.append(at)
            at -= nodes[at].Length + 1
        pending.append((index, True))
        pending.extend((argument, False) for argument in reversed(arguments))
    return Expression.from_nodes(out, feature_names)


def _operon_node(node: Any, kind: str, columns: dict[int, int], names: tuple[str, ...]) -> list[tuple[Any, ...]]:
    if kind == "Constant":
        return [("const", float(node.Value))]
    if kind == "Variable":
        name = names[columns[node.HashValue]]
        weight = float(node.Value)
        return [("var", name)] if weight == 1.0 else [("const", weight), ("var", name), ("mul",)]
    ours = _ENGINE_NODES.get(kind)
    if ours is None or node.Arity != OPERATORS[ours]:
        raise ValueError(f"the engine produced a {kind} node with {node.Arity} arguments, "
                         f"outside the closed operator set {', '.join(OPERATORS)}")
    return [(ours,)]


def regression_scores(y_true: np.ndarray, y_predicted: np.ndarray) -> dict[str, float]:
    """MAE, MSE and R^2 (1 - SSE / total sum of squares, as scikit-learn); NaN when any prediction
    is not finite."""
    y_true = np.asarray(y_true, dtype=np.float64)
    y_predicted = np.asarray(y_predicted, dtype=np.float64)
    if not np.all(np.isfinite(y_predicted)):
        return {"mae": math.nan, "mse": math.nan, "r2": math.nan}
    error = y_true - y_predicted
    total = float(np.sum((y_true - y_true.mean()) ** 2))
    sse = float(np.sum(error ** 2))
    r2 = 1.0 - sse / total if total > 0 else (1.0 if sse == 0 else 0.0)
    return {"mae": float(np.mean(np.abs(error))), "mse": sse / len(y_true), "r2": r2}


def front_scores(front: list[Expression], X: Any, y: Any, *, prefix: str = "") -> pd.DataFrame:
    """One row per expression: length, depth, infix (4 digits) and MAE, MSE, R^2 on (X, y), the
    score columns named `<prefix>mae` etc."""
    rows = []
    for expression in front:
        scores = regression_scores(y, expression.predict(X))
        rows.append({"length": expression.length, "depth": expression.depth, "infix": str(expression),
                     **{prefix + key: value for key, value in scores.items()}})
    return pd.DataFrame(rows, columns=["length", "depth", "infix", *(prefix + key for key in ("mae", "mse", "r2"))])


def pareto_front(candidates: list[Expression], X: np.ndarray, y: np.ndarray, max_length: int) -> list[Expression]:
    """The best candidate (by MSE on X, y) at each length up to `max_length`, keeping only those
    strictly better than every shorter one; candidates with non-finite values on X are dropped.
    Ties go to the earlier candidate."""
    scored = []
    for order, expression in enumerate(candidates):
        if expression.length > max_length:
            continue
        mse = regression_scores(y, expression.predict(X))["mse"]
        if math.isfinite(mse):
            scored.append((expression.length, mse, order, expression))
    front: list[Expression] = []
    best = math.inf
    for _, mse, _, expression in sorted(scored, key=lambda item: item[:3]):
        if mse < best:
            front.append(expression)
            best = mse
    return front


def choose_best(r2: np.ndarray, tolerance: float) -> int:
    """Index of the first (shortest) entry whose R^2 is within `tolerance` of the highest finite one."""
    r2 = np.asarray(r2, dtype=np.float64)
    finite = np.isfinite(r2)
    if not finite.any():
        return len(r2) - 1
    return int(np.flatnonzero(finite & (r2 >= r2[finite].max() - tolerance))[0])
