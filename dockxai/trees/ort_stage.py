"""The `fit-ort` stage: one optimal regression tree per depth for an action, and the search log.

For every depth 1..max_depth and every lasso weight, an OptimalTreeRegressor is fit on the
training split with cp tuned on the validation split; the tree with the best validation R^2 of
each depth is written to `<data_dir>/models/ort/<action>/depth_<d>.json` (raw units: splits read
in metres, m/s and radians), and every fit is logged to `<data_dir>/metrics/ort_<action>.parquet`
(the thesis' Figure 4.8 and Tables 4.4-4.8 come from it).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd
from joblib import Parallel, delayed

from dockxai.dataset import episodes_path, load_episodes
from dockxai.errors import DockxaiError
from dockxai.progress import progress_bar
from dockxai.storage import provenance, write_table
from dockxai.trees.ort import OptimalTreeRegressor
from dockxai.trees.stages import ActionSplits, check_action, check_lambdas, save_best_per_depth, split_scores

DEFAULT_LAMBDAS = (1e-5, 1e-4, 5e-3, 1e-3)
"""Lasso weights tried at every depth (thesis Table 3.4)."""
LAMBDAS_EXAMPLE = "1e-5,1e-4,5e-3,1e-3"

DEPTH_LIMIT = 20
"""Deepest tree `fit-ort` accepts."""

LOG_COLUMNS = (
    "action", "depth", "regression_lambda", "cp", "restarts", "n_leaves", "training_objective",
    "validation_mae", "validation_mse", "validation_r2", "test_mae", "test_mse", "test_r2",
    "fit_seconds", "chosen",
)
"""Columns of the search log, one row per (depth, lambda) fit."""


def fit_ort(
    data_dir: str | Path,
    *,
    action: str,
    max_depth: int = 10,
    lambdas: Sequence[float] = DEFAULT_LAMBDAS,
    restarts: int = 4,
    jobs: int = -1,
    seed: int = 0,
    quiet: bool = False,
    min_samples_leaf: int = 20,
    max_bins: int = 64,
) -> dict[str, pd.DataFrame]:
    """Fit, choose and write the ORTs of `action` (one of ACTION_COLUMNS, or "all").

    The fits run in parallel over `jobs` processes (-1: all cores); the files do not depend on
    it. Returns the search log of each action (LOG_COLUMNS). Arguments and the dataset are
    checked before anything is written; problems raise DockxaiError.
    """
    actions = _check_arguments(action, max_depth, lambdas, restarts, jobs)
    episodes = load_episodes(data_dir)
    data = {name: ActionSplits.of(episodes, name) for name in actions}
    settings = {"max_depth": max_depth, "lambdas": list(lambdas), "restarts": restarts,
                "min_samples_leaf": min_samples_leaf, "max_bins": max_bins}
    data_dir = Path(data_dir)
    logs = {}
    with progress_bar(quiet=quiet) as progress:
        task = progress.add_task("fit-ort", total=len(actions) * max_depth * len(lambdas), status="")
        for name in actions:
            fits = _fit_all(data[name], name, settings, jobs, seed, progress, task)
            logs[name] = _write_results(data_dir, name, fits, settings, seed)
    return logs


def _check_arguments(action: str, max_depth: int, lambdas: Sequence[float], restarts: int,
                     jobs: int) -> tuple[str, ...]:
    actions = check_action(action)
    if not 1 <= max_depth <= DEPTH_LIMIT:
        raise DockxaiError(f"--max-depth must be between 1 and {DEPTH_LIMIT}, got {max_depth}")
    check_lambdas(lambdas, LAMBDAS_EXAMPLE)
    if restarts < 1:
        raise DockxaiError(f"--restarts must be at least 1, got {restarts}")
    if jobs != -1 and jobs < 1:
        raise DockxaiError(f"--jobs must be -1 (all cores) or at least 1, got {jobs}")
    return actions


def _fit_all(splits: ActionSplits, action: str, settings: dict[str, Any], jobs: int, seed: int, progress: Any,
             task: Any) -> list[tuple[dict[str, Any], OptimalTreeRegressor]]:
    """Every (depth, lambda) fit of one action, deepest first so that parallel workers stay busy."""
    configurations = [(depth, value) for depth in range(settings["max_depth"], 0, -1) for value in settings["lambdas"]]
    fits = []
    jobs_iterator = Parallel(n_jobs=jobs, return_as="generator_unordered")(
        delayed(_fit_one)(splits, action, depth, value, settings, seed) for depth, value in configurations
    )
    for row, model in jobs_iterator:
        fits.append((row, model))
        progress.update(task, advance=1, status=f"{action} depth {row['depth']} lambda {row['regression_lambda']:g}")
    return sorted(fits, key=lambda fit: (fit[0]["depth"], settings["lambdas"].index(fit[0]["regression_lambda"])))


def _fit_one(splits: ActionSplits, action: str, depth: int, regression_lambda: float, settings: dict[str, Any],
             seed: int) -> tuple[dict[str, Any], OptimalTreeRegressor]:
    model = OptimalTreeRegressor(
        max_depth=depth,
        min_samples_leaf=settings["min_samples_leaf"],
        cp="auto",
        regression_lambda=regression_lambda,
        n_restarts=settings["restarts"],
        max_bins=settings["max_bins"],
        random_state=seed,
    )
    started = time.perf_counter()
    model.fit(*splits.train, *splits.validation)
    seconds = time.perf_counter() - started
    row = {
        "action": action, "depth": depth, "regression_lambda": regression_lambda, "cp": model.cp_,
        "restarts": settings["restarts"], "n_leaves": model.tree_.n_leaves, "training_objective": model.objective_,
        **split_scores("validation", model, *splits.validation), **split_scores("test", model, *splits.test),
        "fit_seconds": seconds,
    }
    return row, model


def _write_results(data_dir: Path, action: str, fits: list[tuple[dict[str, Any], OptimalTreeRegressor]],
                   settings: dict[str, Any], seed: int) -> pd.DataFrame:
    """Save the best tree of each depth (by validation R^2) and the search log; returns the log."""
    log = save_best_per_depth(data_dir, "fit-ort", "ort", action, fits, LOG_COLUMNS, settings, seed)
    write_table(log, data_dir / "metrics" / f"ort_{action}.parquet",
                provenance("fit-ort", parameters={**settings, "action": action}, seed=seed,
                           inputs=[episodes_path(data_dir)]))
    return log
