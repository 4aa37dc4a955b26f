"""Symbolic regression engines: Operon (our `SymbolicRegressor`) against gplearn, and the budget
that gives a useful f3 front.

Parts (run one at a time; each prints its figures):

    known    both engines on y = 0.5 tanh(2 u) - 0.3 v r (5000 training rows, 2000 test rows) with
             the same number of evaluations (20,000): Operon on seeds 0-2, gplearn (ten times
             slower per evaluation) on seed 0; then Operon with 50,000 evaluations on seeds 0-2.
    f3       both engines on action f3 of the docking data with about the same CPU time (~60 s):
             Operon 120,000 evaluations on 10,000 training rows, gplearn 1000 x 22 on the same rows.
    budget   Operon on f3 at 30k / 60k / 120k evaluations: time and test R^2, then R^2 by length
             of the 120k front (validation and test).

Both engines run single-threaded on the same operators: + - * /, tanh, exp, abs, sqrt (gplearn's
are protected: / gives 1 where |b| < 0.001, sqrt is sqrt(|a|); exp is clipped at 50 here).
Time is reported as CPU seconds of this process (one core) beside wall seconds: on a shared
machine the wall time also counts waiting for the core. PySR is not compared: it needs Julia and
its packages downloaded at run time, which this machine cannot do.

The docking data: a data directory made by `dockxai collect` (default /tmp/sr-data, or
--data-dir DIR), read with pandas, split by its `split` column.

    python bench/bench_sr.py known|f3|budget [--data-dir DIR]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import pandas as pd
from gplearn.functions import make_function
from gplearn.genetic import SymbolicRegressor as GplearnRegressor

from dockxai import STATE_COLUMNS
from dockxai.symbolic import SymbolicRegressor, regression_scores

ACTION = "f3"
ROWS = 10_000
F3_EVALUATIONS = 120_000
KNOWN_EVALUATIONS = 20_000
GPLEARN_F3_GENERATIONS = 22  # about the CPU time of Operon's 120,000 evaluations


def _exp(x: np.ndarray) -> np.ndarray:
    return np.exp(np.minimum(x, 50.0))


GPLEARN_FUNCTIONS = ("add", "sub", "mul", "div", "sqrt", "abs",
                     make_function(function=np.tanh, name="tanh", arity=1, wrap=False),
                     make_function(function=_exp, name="exp", arity=1, wrap=False))


def timed(fit) -> tuple[object, float, float]:
    """(result of fit(), wall seconds, CPU seconds of this process)."""
    wall, cpu = time.perf_counter(), time.process_time()
    result = fit()
    return result, time.perf_counter() - wall, time.process_time() - cpu


def known_data(n: int, rng: np.random.Generator) -> tuple[pd.DataFrame, pd.Series]:
    X = pd.DataFrame(rng.uniform(-1, 1, (n, 3)), columns=["u", "v", "r"])
    return X, 0.5 * np.tanh(2 * X["u"]) - 0.3 * X["v"] * X["r"]


def gplearn(generations: int, seed: int, names: list[str]) -> GplearnRegressor:
    # parsimony 1e-4: the default 1e-3 is as large as the targets' variance here and wins over fit.
    return GplearnRegressor(population_size=1000, generations=generations, function_set=GPLEARN_FUNCTIONS,
                            metric="mse", parsimony_coefficient=1e-4, feature_names=names, random_state=seed)


def row(engine: str, evaluations: int, seed: int, wall: float, cpu: float, r2: float, length: int, text: str) -> dict:
    return {"engine": engine, "evaluations": evaluations, "seed": seed, "wall_s": wall, "cpu_s": cpu, "test_r2": r2,
            "length": length, "expression": text}


def print_table(rows: list[dict], compare_at: int | None = None) -> None:
    """The rows, then the mean ratios of Operon to gplearn (at `compare_at` evaluations, if given)."""
    table = pd.DataFrame(rows)
    with pd.option_context("display.width", 200, "display.max_colwidth", 90, "display.float_format", "{:.4f}".format):
        print(table.to_string(index=False))
    if compare_at is not None:
        table = table[table["evaluations"] == compare_at]
    mean = table.groupby("engine")[["cpu_s", "test_r2", "length"]].mean()
    if {"pyoperon", "gplearn"} <= set(mean.index):
        ours, peer = mean.loc["pyoperon"], mean.loc["gplearn"]
        print(f"pyoperon / gplearn: CPU time x{ours.cpu_s / peer.cpu_s:.2f}, length x{ours.length / peer.length:.2f}, "
              f"test R^2 {ours.test_r2:.4f} vs {peer.test_r2:.4f} (1 - R^2 x{(1 - ours.test_r2) / (1 - peer.test_r2):.3g})")


def part_known() -> None:
    rng = np.random.default_rng(0)
    (X, y), (X_val, y_val), (X_test, y_test) = known_data(5000, rng), known_data(1000, rng), known_data(2000, rng)
    print(f"known formula 0.5 tanh(2 u) - 0.3 v r (12 nodes); {KNOWN_EVALUATIONS} evaluations per run")
    rows = []
    for evaluations in (KNOWN_EVALUATIONS, 50_000):
        for seed in (0, 1, 2):
            regressor = SymbolicRegressor(population_size=200, max_evaluations=evaluations, max_length=24, random_state=seed)
            model, wall, cpu = timed(lambda regressor=regressor: regressor.fit(X, y, X_val, y_val))
            rows.append(row("pyoperon", evaluations, seed, wall, cpu, regression_r2((X_test, y_test), model.predict),
                            model.best_.length, str(model.best_)))
        if evaluations == KNOWN_EVALUATIONS:
            model, wall, cpu = timed(lambda: gplearn(KNOWN_EVALUATIONS // 1000, 0, list(X.columns)).fit(X, y))
            rows.append(row("gplearn", KNOWN_EVALUATIONS, 0, wall, cpu, regression_r2((X_test, y_test), model.predict),
                            model._program.length_, str(model._program)))
    print_table(rows, compare_at=KNOWN_EVALUATIONS)


def docking(data_dir: Path) -> dict[str, tuple[pd.DataFrame, pd.Series]]:
    episodes = pd.read_parquet(data_dir / "episodes.parquet")
    parts = {}
    for split in ("train", "validation", "test"):
        rows = episodes[episodes["split"] == split]
        parts[split] = (rows[list(STATE_COLUMNS)].reset_index(drop=True), rows[ACTION].reset_index(drop=True))
    return parts


def subsample(X: pd.DataFrame, y: pd.Series, rows: int) -> tuple[pd.DataFrame, pd.Series]:
    """The same seeded subset of training rows that SymbolicRegressor(max_samples=rows, random_state=0) searches on."""
    chosen = np.sort(np.random.default_rng(0).choice(len(X), rows, replace=False))
    return X.iloc[chosen], y.iloc[chosen]


def fit_f3(parts: dict, evaluations: int) -> tuple[SymbolicRegressor, float, float]:
    return timed(lambda: SymbolicRegressor(max_evaluations=evaluations, max_samples=ROWS, random_state=0)
                 .fit(*parts["train"], *parts["validation"]))


def part_f3(data_dir: Path) -> None:
    parts = docking(data_dir)
    n = {split: len(parts[split][0]) for split in parts}
    print(f"{ACTION} from {data_dir}: {n}; engines search {ROWS} training rows")
    rows = []
    model, wall, cpu = fit_f3(parts, F3_EVALUATIONS)
    rows.append(row("pyoperon", F3_EVALUATIONS, 0, wall, cpu, regression_r2(parts["test"], model.predict),
                    model.best_.length, str(model.best_)))
    X, y = subsample(*parts["train"], ROWS)
    with np.errstate(all="ignore"):  # gplearn's protected division still overflows on the way
        peer, wall, cpu = timed(lambda: gplearn(GPLEARN_F3_GENERATIONS, 0, list(X.columns)).fit(X, y))
    rows.append(row("gplearn", GPLEARN_F3_GENERATIONS * 1000, 0, wall, cpu, regression_r2(parts["test"], peer.predict),
                    peer._program.length_, str(peer._program)))
    print_table(rows)


def part_budget(data_dir: Path) -> None:
    parts = docking(data_dir)
    print(f"{ACTION}: Operon budget (evaluations) against time and R^2; {ROWS} training rows searched")
    results = []
    for evaluations in (30_000, 60_000, F3_EVALUATIONS):
        model, wall, cpu = fit_f3(parts, evaluations)
        results.append({"evaluations": evaluations, "generations": model.engine_["generations"], "wall_s": wall,
                        "cpu_s": cpu, "front": len(model.front_), "best_length": model.best_.length,
                        "validation_r2": model.front_metrics_["validation_r2"].iloc[model.best_index_],
                        "test_r2": regression_r2(parts["test"], model.predict)})
    with pd.option_context("display.width", 200, "display.float_format", "{:.4f}".format):
        print(pd.DataFrame(results).to_string(index=False))
        print(f"\nR^2 by length, {F3_EVALUATIONS} evaluations (best_ = length {model.best_.length}):")
        table = model.front_metrics_[["length", "train_r2", "validation_r2"]].copy()
        table["test_r2"] = [regression_r2(parts["test"], expression.predict) for expression in model.front_]
        table["expression"] = [str(expression) for expression in model.front_]
        with pd.option_context("display.max_colwidth", 140):
            print(table.to_string(index=False))


def regression_r2(part: tuple[pd.DataFrame, pd.Series], predict) -> float:
    """Test R^2 (NaN when a prediction is not finite, where scikit-learn would raise)."""
    X, y = part
    return regression_scores(y.to_numpy(), predict(X))["r2"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("part", choices=["known", "f3", "budget"])
    parser.add_argument("--data-dir", type=Path, default=Path("/tmp/sr-data"))
    arguments = parser.parse_args()
    if arguments.part == "known":
        part_known()
    elif arguments.part == "f3":
        part_f3(arguments.data_dir)
    else:
        part_budget(arguments.data_dir)


if __name__ == "__main__":
    main()
