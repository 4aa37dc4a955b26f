"""Fit time and test R^2 of the Linear Model Tree (681 leaves) beside two peers, in one run.

Peers: LightGBM with `linear_tree=True` (one booster per action, one tree of 681 leaves, learning
rate 1 so the single tree is the whole model) and scikit-learn CART with 681 leaves followed by an
ordinary least squares fit in every leaf. All three get the same minimum leaf size and one thread.
The LMT runs twice: with its defaults (every bin edge a candidate threshold) and with
`n_thresholds=32` (random thresholds, the thesis' setting), so one run shows what the full
threshold search costs and gains.
Data: the train/test splits of `--data-dir DIR/episodes.parquet` (default data/) if it exists,
otherwise the synthetic stand-in of the same shape (194k x 9 -> 5). Then a sharp piecewise-linear
map (4 linear regions, 8 leaves) where a threshold missed costs accuracy. Target: LMT fit
<= 30 s and R^2 >= both peers. The CPU may be shared: read times as upper bounds, and the ratios
to the peers of the same run as the comparable figure.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import lightgbm
import numpy as np
from sklearn.linear_model import LinearRegression
from sklearn.metrics import r2_score
from sklearn.tree import DecisionTreeRegressor

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import docking_like  # noqa: E402

from dockxai import ACTION_COLUMNS  # noqa: E402
from dockxai.trees import LinearModelTreeRegressor  # noqa: E402

N_LEAVES = 681
MIN_SAMPLES_LEAF = 50
DATA = Path(__file__).parents[1] / "data"


def load_data(data: Path) -> tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(description, X_train, Y_train, X_test, Y_test)."""
    if (data / "episodes.parquet").exists():
        from dockxai.dataset import split_arrays
        from dockxai.layout import DataDir

        episodes = DataDir(data).episodes.read()
        return (f"{data}/episodes.parquet", *split_arrays(episodes, "train"), *split_arrays(episodes, "test"))
    X_train, Y_train = docking_like(194_000, seed=0)
    X_test, Y_test = docking_like(40_000, seed=1)
    return ("synthetic docking_like", X_train, Y_train, X_test, Y_test)


def fit_lmt(X: np.ndarray, Y: np.ndarray, **parameters):
    model = LinearModelTreeRegressor(max_leaves=N_LEAVES, min_samples_leaf=MIN_SAMPLES_LEAF, random_state=0,
                                     **parameters)
    return model.fit(X, Y).predict


def four_region_map(n_rows: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(X (n, 9), y (n, 1)): y linear in every quadrant cut at x0 = 0.137, x1 = -0.291, with jumps."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n_rows, 9))
    region = 2 * (X[:, 0] > 0.137) + (X[:, 1] > -0.291)
    slopes = np.array([[1.0, -2.0, 0.5], [-1.5, 0.3, 2.0], [0.2, 1.7, -1.0], [2.5, -0.4, 0.0]])
    offsets = np.array([0.0, 1.0, -0.8, 0.4])
    y = offsets[region] + np.einsum("ij,ij->i", slopes[region], X[:, [0, 1, 2]]) + 0.02 * rng.normal(size=n_rows)
    return X, y[:, None]


def sharp_map_check() -> None:
    """Test R^2 of 8-leaf LMTs on `four_region_map`: defaults, 32 random thresholds, and every bin."""
    X, y = four_region_map(50_000, seed=0)
    X_test, y_test = four_region_map(50_000, seed=1)
    print("\nsharp 4-region map, 50k rows, 8 leaves, min 50 samples per leaf:")
    for name, parameters in [("defaults", {}), ("n_thresholds=32", {"n_thresholds": 32}),
                             ("n_thresholds=None", {"n_thresholds": None})]:
        model = LinearModelTreeRegressor(max_leaves=8, min_samples_leaf=MIN_SAMPLES_LEAF, random_state=0, **parameters)
        start = time.perf_counter()
        model.fit(X, y)
        seconds = time.perf_counter() - start
        print(f"  {name:<18} fit {seconds:6.2f} s  test R2 {r2_score(y_test, model.predict(X_test)):.4f}")


def fit_lightgbm(X: np.ndarray, Y: np.ndarray):
    boosters = [
        lightgbm.LGBMRegressor(
            linear_tree=True, num_leaves=N_LEAVES, n_estimators=1, learning_rate=1.0,
            min_child_samples=MIN_SAMPLES_LEAF, n_jobs=1, verbose=-1, random_state=0,
        ).fit(X, Y[:, output])
        for output in range(Y.shape[1])
    ]
    return lambda X_new: np.column_stack([booster.predict(X_new) for booster in boosters])


def fit_cart_ols(X: np.ndarray, Y: np.ndarray):
    cart = DecisionTreeRegressor(max_leaf_nodes=N_LEAVES, min_samples_leaf=MIN_SAMPLES_LEAF, random_state=0).fit(X, Y)
    leaves = cart.apply(X)
    models = {leaf: LinearRegression().fit(X[leaves == leaf], Y[leaves == leaf]) for leaf in np.unique(leaves)}

    def predict(X_new: np.ndarray) -> np.ndarray:
        new_leaves = cart.apply(X_new)
        prediction = np.empty((X_new.shape[0], Y.shape[1]))
        for leaf in np.unique(new_leaves):
            prediction[new_leaves == leaf] = models[leaf].predict(X_new[new_leaves == leaf])
        return prediction

    return predict


def main() -> None:
    arguments = sys.argv[1:]
    data = Path(arguments[arguments.index("--data-dir") + 1]) if "--data-dir" in arguments else DATA
    source, X_train, Y_train, X_test, Y_test = load_data(data)
    print(f"data: {source}; train {X_train.shape} -> {Y_train.shape[1]}, test {X_test.shape[0]} rows; "
          f"{N_LEAVES} leaves, min {MIN_SAMPLES_LEAF} samples per leaf, 1 thread")
    results = {}
    runs = [("lmt", fit_lmt), ("lmt n_thresholds=32", lambda X, Y: fit_lmt(X, Y, n_thresholds=32)),
            ("lightgbm linear_tree", fit_lightgbm), ("cart + ols leaves", fit_cart_ols)]
    for name, fit in runs:
        start = time.perf_counter()
        predict = fit(X_train, Y_train)
        seconds = time.perf_counter() - start
        prediction = predict(X_test)
        results[name] = (seconds, r2_score(Y_test, prediction, multioutput="raw_values"), r2_score(Y_test, prediction))
    header = f"{'model':<22}{'fit s':>8}" + "".join(f"{a:>9}" for a in ACTION_COLUMNS) + f"{'mean R2':>9}"
    print(header)
    for name, (seconds, per_action, mean) in results.items():
        print(f"{name:<22}{seconds:>8.2f}" + "".join(f"{r:>9.4f}" for r in per_action) + f"{mean:>9.4f}")
    lmt_seconds, lmt_r2, lmt_mean = results["lmt"]
    for name in ("lightgbm linear_tree", "cart + ols leaves"):
        seconds, per_action, mean = results[name]
        print(f"lmt vs {name}: fit time ratio {lmt_seconds / seconds:.2f}, "
              f"R2 difference per action {np.array2string(lmt_r2 - per_action, precision=4)}, mean {lmt_mean - mean:+.4f}")
    meets = lmt_seconds <= 30 and all(np.all(lmt_r2 >= results[n][1]) for n in ("lightgbm linear_tree",
                                                                                 "cart + ols leaves"))
    print(f"target (fit <= 30 s, R2 >= both peers on every action): {'met' if meets else 'NOT met'}")
    sharp_map_check()


if __name__ == "__main__":
    main()
