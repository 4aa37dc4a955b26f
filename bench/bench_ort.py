"""ORT accuracy and time on the docking data and the UCI yacht data, beside greedy CART with
least-squares leaves and LightGBM's linear tree.

Docking data (data/episodes.parquet if `make all` made it, else a synthetic stand-in of the same
shape), action f3:
1. the real stage `fit-ort --action f3 --max-depth 10 --jobs 2` timed (target <= 180 s on 2
   cores), and per depth its chosen tree's test R^2 beside the two peers of that depth, fitted on
   the same training rows (min 20 rows per leaf, 64 bins, one thread each), with their fit times;
   every R^2 twice, of the leaf models and of their predictions clipped to the training range of
   the action (the ORT predicts the latter, `bound_predictions`);
2. at depths 1..4 and one lambda, the binned search (`exact_depth=0`, the default beyond depth 1),
   the binned one whose split thresholds are then refined exactly (`refine_thresholds=True`), the
   exact one (`exact_depth=1`, the default at depth 1) and the exact one from the depth-2
   programme (`exact_depth=2`): training objective at cp = 0 and test R^2 with cp tuned.
Yacht data (../shared/reference/yacht_hydrodynamics.data beside the project, or `--yacht PATH`): 308 hull forms, the
residuary resistance from six hull and speed parameters, split 60/20/20 at random (seed 0); at
depths 1..4 the ORT (lambda chosen on validation, as fit-ort does) beside the same peers.
`--quick`: 30k synthetic rows and depths 1..4, a smoke run of the same code.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import lightgbm
import numpy as np
from sklearn.linear_model import LinearRegression
from sklearn.metrics import r2_score
from sklearn.tree import DecisionTreeRegressor

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import episodes_into  # noqa: E402

from dockxai.dataset import split_arrays  # noqa: E402
from dockxai.layout import DataDir  # noqa: E402
from dockxai.stages import fit_ort  # noqa: E402
from dockxai.trees import OptimalTreeRegressor  # noqa: E402

ACTION = "f3"
JOBS = 2
MIN_SAMPLES_LEAF = 20
MAX_BINS = 64
TARGET_SECONDS = 180.0
YACHT = Path(__file__).resolve().parents[2] / "shared" / "reference" / "yacht_hydrodynamics.data"


class CartLeastSquares:
    """Greedy CART (scikit-learn, squared error) with a least-squares linear model in every leaf."""

    def __init__(self, depth: int, min_samples_leaf: int) -> None:
        self.tree = DecisionTreeRegressor(max_depth=depth, min_samples_leaf=min_samples_leaf, random_state=0)

    def fit(self, X: np.ndarray, y: np.ndarray) -> CartLeastSquares:
        self.tree.fit(X, y)
        leaves = self.tree.apply(X)
        self.models = {leaf: LinearRegression().fit(X[leaves == leaf], y[leaves == leaf]) for leaf in np.unique(leaves)}
        return self

    def predict(self, X: np.ndarray) -> np.ndarray:
        leaves = self.tree.apply(X)
        prediction = np.empty(len(X))
        for leaf, model in self.models.items():
            rows = leaves == leaf
            if rows.any():
                prediction[rows] = model.predict(X[rows])
        return prediction


def lightgbm_tree(depth: int, min_samples_leaf: int) -> lightgbm.LGBMRegressor:
    return lightgbm.LGBMRegressor(linear_tree=True, n_estimators=1, learning_rate=1.0, max_depth=depth,
                                  num_leaves=2**depth, min_child_samples=min_samples_leaf, max_bin=MAX_BINS,
                                  n_jobs=1, verbose=-1, random_state=0)


def timed_test_r2(model, X, y, X_test, y_test) -> tuple[float, str]:
    """(fit seconds, "test R^2 / with predictions clipped to the training range of y", as the ORT clips)."""
    started = time.perf_counter()
    model.fit(X, y)
    seconds, prediction = time.perf_counter() - started, model.predict(X_test)
    return seconds, f"{r2_score(y_test, prediction):.4f}/{r2_score(y_test, np.clip(prediction, y.min(), y.max())):.4f}"


def peers_row(depth: int, min_leaf: int, X, y, X_test, y_test) -> str:
    cart_seconds, cart_r2 = timed_test_r2(CartLeastSquares(depth, min_leaf), X, y, X_test, y_test)
    gbm_seconds, gbm_r2 = timed_test_r2(lightgbm_tree(depth, min_leaf), X, y, X_test, y_test)
    return f"{cart_r2:>13} {cart_seconds:>6.2f} | {gbm_r2:>13} {gbm_seconds:>6.2f}"


def docking(quick: bool) -> None:
    max_depth = 4 if quick else 10
    with tempfile.TemporaryDirectory() as temporary:
        data_dir = Path(temporary)
        source = episodes_into(data_dir, 30_000 if quick else 194_000, collected=not quick)
        episodes = DataDir(data_dir).episodes.read()
        (X, Y), (X_val, Y_val), (X_test, Y_test) = (split_arrays(episodes, split, (ACTION,))
                                                   for split in ("train", "validation", "test"))
        y, y_val, y_test = Y[:, 0], Y_val[:, 0], Y_test[:, 0]
        config = fit_ort.Config(action=ACTION, max_depth=max_depth, jobs=JOBS)
        print(f"docking data: {source}; train {len(y)} rows, validation {len(y_val)}, test {len(y_test)}; "
              f"action {ACTION}; lambdas {list(config.lambdas)}, restarts {config.restarts} (deeper than "
              f"{fit_ort.READABLE_DEPTH}: {config.deep_restarts}), --jobs {JOBS}", flush=True)
        started = time.perf_counter()
        log = fit_ort.run(config, DataDir(data_dir), quiet=True).logs[ACTION]
        total = time.perf_counter() - started

    print(f"\n{'depth':>5} {'ORT R2':>13} {'lambda':>7} {'won':>4} {'leaves':>6} {'fit s':>6} | {'CART+LS R2':>13} "
          f"{'s':>6} | {'LightGBM R2':>13} {'s':>6}   (test R^2 unclipped/clipped to the training range of {ACTION}, as "
          "the ORT predicts; ORT fit s: all lambdas, summed over workers; LightGBM's linear leaves read only the "
          "features split on along their path)")
    for depth, rows in log.groupby("depth"):
        best = rows[rows["chosen"]].iloc[0]
        ort_r2 = f"{best['test_r2_unbounded']:.4f}/{best['test_r2']:.4f}"
        print(f"{depth:>5} {ort_r2:>13} {best['regression_lambda']:>7g} "
              f"{best['winning_restart'] + 1:>2}/{best['restarts']:<1} {best['n_leaves']:>6} "
              f"{rows['fit_seconds'].sum():>6.1f} | {peers_row(depth, MIN_SAMPLES_LEAF, X, y, X_test, y_test)}",
              flush=True)
    print(f"fit-ort {ACTION}, depths 1..{max_depth}: {total:.0f} s wall (target <= {TARGET_SECONDS:.0f} s: "
          f"{'met' if total <= TARGET_SECONDS else 'NOT met'})", flush=True)

    regression_lambda = config.lambdas[0]
    print(f"\nbinned / binned, thresholds refined / exact / exact from the depth-2 programme, lambda "
          f"{regression_lambda:g}, {config.restarts} restarts: training objective at cp = 0, test R^2 with cp tuned, "
          "its fit s")
    variants = ({"exact_depth": 0}, {"exact_depth": 0, "refine_thresholds": True}, {"exact_depth": 1},
                {"exact_depth": 2})
    for depth in range(1, 5):
        cells = []
        for variant in variants:
            settings = dict(max_depth=depth, min_samples_leaf=MIN_SAMPLES_LEAF, regression_lambda=regression_lambda,
                            n_restarts=config.restarts, max_bins=MAX_BINS, random_state=0, n_jobs=JOBS, **variant)
            untuned = OptimalTreeRegressor(cp=0.0, **settings).fit(X, y)
            started = time.perf_counter()
            tuned = OptimalTreeRegressor(**settings).fit(X, y, X_val, y_val)
            cells.append((untuned.objective_, tuned.score(X_test, y_test), time.perf_counter() - started))
        objective, r2, seconds = (" / ".join(f"{cell[k]:{spec}}" for cell in cells) for k, spec in
                                  ((0, ".6f"), (1, ".4f"), (2, ".1f")))
        print(f"  depth {depth}: objective {objective}  test R^2 {r2}  fit {seconds} s", flush=True)


def yacht(path: Path) -> None:
    if not path.exists():
        print(f"\nyacht data: {path} not found, skipped (pass --yacht PATH)")
        return
    data = np.loadtxt(path, skiprows=2)
    X, y = data[:, :-1], data[:, -1]
    order = np.random.default_rng(0).permutation(len(y))
    train, validation, test = np.split(order, [int(0.6 * len(y)), int(0.8 * len(y))])
    min_leaf = 10
    print(f"\nyacht data: {len(y)} rows, train {len(train)}, validation {len(validation)}, test {len(test)}; "
          f"min {min_leaf} rows per leaf")
    print(f"{'depth':>5} {'ORT R2':>13} {'lambda':>7} {'leaves':>6} {'fit s':>6} | {'CART+LS R2':>13} {'s':>6} | "
          f"{'LightGBM R2':>13} {'s':>6}   (test R^2 unclipped/clipped to the training range)")
    for depth in range(1, 5):
        fits, seconds = [], 0.0
        for regression_lambda in fit_ort.Config.lambdas:
            model = OptimalTreeRegressor(max_depth=depth, min_samples_leaf=min_leaf, regression_lambda=regression_lambda,
                                         n_restarts=fit_ort.Config.restarts, random_state=0)
            started = time.perf_counter()
            model.fit(X[train], y[train], X[validation], y[validation])
            seconds += time.perf_counter() - started
            fits.append((model.score(X[validation], y[validation]), regression_lambda, model))
        _, regression_lambda, model = max(fits, key=lambda fit: fit[0])
        ort_r2 = f"{r2_score(y[test], model.raw_tree().predict(X[test])[:, 0]):.4f}/{model.score(X[test], y[test]):.4f}"
        print(f"{depth:>5} {ort_r2:>13} {regression_lambda:>7g} {model.tree_.n_leaves:>6} "
              f"{seconds:>6.1f} | {peers_row(depth, min_leaf, X[train], y[train], X[test], y[test])}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="30k synthetic rows, depths 1..4")
    parser.add_argument("--yacht", type=Path, default=YACHT, help="the UCI yacht hydrodynamics data file")
    options = parser.parse_args()
    docking(options.quick)
    yacht(options.yacht)


if __name__ == "__main__":
    main()
