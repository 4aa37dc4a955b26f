"""`fit-ort --action f3 --max-depth 10` timed per depth, beside LightGBM's linear tree and our LMT.

Runs the real stage (all depths 1..10, the four lambdas of thesis Table 3.4, --jobs 2) on a copy
of data/episodes.parquet if it exists, otherwise on a synthetic stand-in of the same shape (500
episodes, 194k rows, split 80/5/15 by episode), in a temporary data directory. Per depth it prints
the fit time of all lambdas and the best validation R^2, beside a LightGBM tree with linear leaves
and our greedy LMT of the same depth (min 20 samples per leaf, 64 bins, one thread each), then how
the time of one ORT fit grows with the number of rows. Target: the whole stage <= 300 s on 2 cores.
`--quick`: 30k rows and depths 1..5, a smoke run of the same code.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import lightgbm
from sklearn.metrics import r2_score

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import episodes_into  # noqa: E402

from dockxai.dataset import split_arrays  # noqa: E402
from dockxai.layout import DataDir  # noqa: E402
from dockxai.stages import fit_ort  # noqa: E402
from dockxai.trees import LinearModelTreeRegressor, OptimalTreeRegressor  # noqa: E402

ACTION = "f3"
RESTARTS = 4
JOBS = 2
MIN_SAMPLES_LEAF = 20
MAX_BINS = 64
TARGET_SECONDS = 300.0


def peer_fit(model, X, y, X_val, y_val) -> tuple[float, float]:
    """(fit seconds, validation R^2)."""
    started = time.perf_counter()
    model.fit(X, y)
    return time.perf_counter() - started, r2_score(y_val, model.predict(X_val))


def lightgbm_tree(depth: int) -> lightgbm.LGBMRegressor:
    return lightgbm.LGBMRegressor(linear_tree=True, n_estimators=1, learning_rate=1.0, max_depth=depth,
                                  num_leaves=2**depth, min_child_samples=MIN_SAMPLES_LEAF, max_bin=MAX_BINS,
                                  n_jobs=1, verbose=-1, random_state=0)


def greedy_lmt(depth: int) -> LinearModelTreeRegressor:
    return LinearModelTreeRegressor(max_depth=depth, max_leaves=2**depth, min_samples_leaf=MIN_SAMPLES_LEAF,
                                    max_bins=MAX_BINS, n_thresholds=None, random_state=0)


def main() -> None:
    quick = "--quick" in sys.argv[1:]
    max_depth = 5 if quick else 10
    with tempfile.TemporaryDirectory() as temporary:
        data_dir = Path(temporary)
        source = episodes_into(data_dir, 30_000 if quick else 194_000, collected=not quick)
        episodes = DataDir(data_dir).episodes.read()
        X, Y = split_arrays(episodes, "train", (ACTION,))
        X_val, Y_val = split_arrays(episodes, "validation", (ACTION,))
        y, y_val = Y[:, 0], Y_val[:, 0]
        print(f"data: {source}; train {X.shape[0]} rows, validation {X_val.shape[0]}; action {ACTION}; "
              f"{RESTARTS} restarts, {len(fit_ort.Config.lambdas)} lambdas, --jobs {JOBS}", flush=True)
        started = time.perf_counter()
        config = fit_ort.Config(action=ACTION, max_depth=max_depth, restarts=RESTARTS, jobs=JOBS)
        log = fit_ort.run(config, DataDir(data_dir), quiet=True).logs[ACTION]
        total = time.perf_counter() - started

    print(f"\n{'depth':>5} {'ORT s':>8} {'ORT R2':>8} {'lambda':>7} {'leaves':>6} | {'LightGBM s':>10} {'R2':>7} "
          f"{'ratio':>6} | {'LMT s':>7} {'R2':>7} {'ratio':>6}")
    for depth, rows in log.groupby("depth"):
        best = rows[rows["chosen"]].iloc[0]
        seconds = rows["fit_seconds"].sum()
        lightgbm_seconds, lightgbm_r2 = peer_fit(lightgbm_tree(depth), X, y, X_val, y_val)
        lmt_seconds, lmt_r2 = peer_fit(greedy_lmt(depth), X, y, X_val, y_val)
        print(f"{depth:>5} {seconds:>8.1f} {best['validation_r2']:>8.4f} {best['regression_lambda']:>7g} "
              f"{best['n_leaves']:>6} | {lightgbm_seconds:>10.2f} {lightgbm_r2:>7.4f} "
              f"{seconds / lightgbm_seconds:>6.0f} | {lmt_seconds:>7.2f} {lmt_r2:>7.4f} {seconds / lmt_seconds:>6.1f}",
              flush=True)
    print("(ORT s: fit seconds of all lambdas of the depth, summed over the two workers; ratio: ORT s / peer s;\n"
          " LightGBM's linear leaves use only the features split on along the leaf's path)")
    print(f"\nfit-ort {ACTION}, depths 1..{max_depth} x {len(fit_ort.Config.lambdas)} lambdas: {total:.0f} s wall "
          f"(target <= {TARGET_SECONDS:.0f} s: {'met' if total <= TARGET_SECONDS else 'NOT met'})", flush=True)

    print("\ngrowth with rows: one ORT fit (lambda 1e-4, cp tuned, "
          f"{RESTARTS} restarts, n_jobs {JOBS}), seconds [ratio to the smallest]")
    sizes = [n for n in (50_000, 100_000, 194_000) if n <= X.shape[0] / 0.8 + 1] if not quick else [10_000, 20_000]
    OptimalTreeRegressor(max_depth=2, n_restarts=1).fit(X[:2000], y[:2000], X_val, y_val)  # load the compiled code
    for depth in (max_depth // 2, max_depth):
        timings = []
        for n_rows in sizes:
            rows = min(int(0.8 * n_rows), X.shape[0])
            model = OptimalTreeRegressor(max_depth=depth, regression_lambda=1e-4, n_restarts=RESTARTS,
                                         min_samples_leaf=MIN_SAMPLES_LEAF, max_bins=MAX_BINS, random_state=0,
                                         n_jobs=JOBS)
            timings.append(peer_fit(model, X[:rows], y[:rows], X_val, y_val)[0])
        cells = "  ".join(f"{n // 1000}k: {t:.1f} [{t / timings[0]:.2f}]" for n, t in zip(sizes, timings))
        print(f"  depth {depth:>2}: {cells}", flush=True)


if __name__ == "__main__":
    main()
