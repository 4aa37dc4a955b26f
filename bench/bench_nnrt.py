"""Fit time and test R^2 of a depth-4 NNRT for f3 (all 50 restarts) beside the ORT of depth 4, in one run.

Data: the train/validation/test splits of data/episodes.parquet if it exists, otherwise the
synthetic stand-in (194k rows, f3 = column 2 of Y) cut 80/5/15 like the 500-episode dataset.
Both trees use the validation split (NNRT: early stopping; ORT: its cp). The NNRT's torch thread
count is measured first on a short fit (1 vs 2 threads). Target: NNRT fit <= 3 minutes and test
R^2 >= 0.95 (the thesis' NNRT reached 0.7547 and did not converge).
"""

from __future__ import annotations

import importlib.util
import sys
import time
from pathlib import Path

import numpy as np
from sklearn.metrics import r2_score

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import docking_like  # noqa: E402

from dockxai import ACTION_COLUMNS  # noqa: E402
from dockxai.trees import NNRTRegressor  # noqa: E402

ACTION = "f3"
DEPTH = 4
REGRESSION_LAMBDA = 1e-6  # the best of fit-nnrt's default grid on this data
THESIS_R2 = 0.7547
DATA = Path(__file__).parents[1] / "data"

Splits = dict[str, tuple[np.ndarray, np.ndarray]]


def load_data() -> tuple[str, Splits]:
    """(description, {split: (X, y)}) for the train, validation and test splits of f3."""
    if (DATA / "episodes.parquet").exists():
        from dockxai.dataset import split_arrays
        from dockxai.layout import DataDir

        episodes = DataDir(DATA).episodes.read()
        splits = {name: split_arrays(episodes, name, (ACTION,)) for name in ("train", "validation", "test")}
        return "data/episodes.parquet", {name: (X, Y[:, 0]) for name, (X, Y) in splits.items()}
    X, Y = docking_like(194_000, seed=0)
    y = Y[:, ACTION_COLUMNS.index(ACTION)]
    train_end, validation_end = int(0.80 * len(y)), int(0.85 * len(y))
    return "synthetic docking_like (rows cut 80/5/15)", {
        "train": (X[:train_end], y[:train_end]),
        "validation": (X[train_end:validation_end], y[train_end:validation_end]),
        "test": (X[validation_end:], y[validation_end:]),
    }


def timed_fit(model, splits: Splits) -> tuple[float, float]:
    """(fit seconds, test R^2) of a model fit on train with the validation split."""
    start = time.perf_counter()
    model.fit(*splits["train"], *splits["validation"])
    seconds = time.perf_counter() - start
    X_test, y_test = splits["test"]
    return seconds, r2_score(y_test, model.predict(X_test))


def main() -> None:
    source, splits = load_data()
    sizes = ", ".join(f"{name} {X.shape[0]}" for name, (X, _) in splits.items())
    print(f"data: {source}; action {ACTION}; rows: {sizes}")

    short = dict(max_depth=DEPTH, regression_lambda=REGRESSION_LAMBDA, n_inits=5, routing_steps=50, max_epochs=10,
                 random_state=0)
    thread_seconds = {count: timed_fit(NNRTRegressor(**short, n_threads=count), splits)[0] for count in (1, 2)}
    threads = min(thread_seconds, key=thread_seconds.get)
    print(f"torch threads, short fit (5 restarts x 50 steps): 1 thread {thread_seconds[1]:.1f} s, "
          f"2 threads {thread_seconds[2]:.1f} s (ratio 2/1 {thread_seconds[2] / thread_seconds[1]:.2f}); using {threads}")

    nnrt = NNRTRegressor(max_depth=DEPTH, regression_lambda=REGRESSION_LAMBDA, n_threads=threads, random_state=0)
    nnrt_seconds, nnrt_r2 = timed_fit(nnrt, splits)
    print(f"nnrt depth {DEPTH}: {nnrt.n_inits} restarts x {nnrt.routing_steps} annealing steps, "
          f"{nnrt.n_iter_} epochs (best {nnrt.best_epoch_}); fit {nnrt_seconds:.1f} s, test R2 {nnrt_r2:.4f}")
    print(f"thesis nnrt depth {DEPTH} (f3): best R2 {THESIS_R2:.4f}; ratio ours/thesis {nnrt_r2 / THESIS_R2:.3f}")

    if importlib.util.find_spec("dockxai.trees.ort") is None:
        print("ort depth 4: skipped (dockxai.trees.ort is not there)")
    else:
        from dockxai.trees.ort import OptimalTreeRegressor

        ort = OptimalTreeRegressor(max_depth=DEPTH, n_restarts=4, random_state=0)
        ort_seconds, ort_r2 = timed_fit(ort, splits)
        print(f"ort depth {DEPTH} (4 restarts, cp tuned on validation): fit {ort_seconds:.1f} s, test R2 {ort_r2:.4f}")
        print(f"nnrt vs ort: fit time ratio {nnrt_seconds / ort_seconds:.2f}, R2 difference {nnrt_r2 - ort_r2:+.4f}")
    meets = nnrt_seconds <= 180 and nnrt_r2 >= 0.95
    print(f"target (nnrt fit <= 180 s, test R2 >= 0.95): {'met' if meets else 'NOT met'}")


if __name__ == "__main__":
    main()
