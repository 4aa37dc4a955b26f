"""The `fit-nnrt` stage: Near-optimal Nonlinear Regression Trees per depth for an action (Algorithm 4).

For every depth 1..max_depth and every ridge weight lambda of the grid, an NNRTRegressor is fit on
the training split with early stopping on the validation split. The tree with the best validation
R^2 of each depth is written to `<data_dir>/models/nnrt/<action>/depth_<d>.json`; every fit's loss
per epoch goes to `<data_dir>/metrics/nnrt_<action>_loss.parquet` (thesis Figure 4.22) and its
validation and test scores to `<data_dir>/metrics/nnrt_<action>.parquet`.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from dockxai.dataset import episodes_path, load_episodes
from dockxai.errors import DockxaiError
from dockxai.progress import progress_bar
from dockxai.storage import provenance, write_table
from dockxai.trees.nnrt import MAX_DEPTH, NNRTRegressor
from dockxai.trees.stages import ActionSplits, check_action, check_lambdas, save_best_per_depth, split_scores

DEFAULT_LAMBDAS = (1e-6, 1e-4, 1e-3)
"""Ridge weights tried at every depth: the thesis' 1e-3 (Table 3.5) and two smaller ones (lambda
is per sample, so it weighs more on large sets; 1e-6 fit the docking data best at depth 4)."""
LAMBDAS_EXAMPLE = "1e-6,1e-4,1e-3"

METRIC_COLUMNS = (
    "action", "depth", "regression_lambda", "validation_mae", "validation_mse", "validation_r2",
    "test_mae", "test_mse", "test_r2", "fit_seconds", "epochs", "chosen",
)
"""Columns of the metrics table, one row per (depth, lambda) fit; `chosen` marks each depth's best."""

LOSS_COLUMNS = ("depth", "regression_lambda", "epoch", "train_loss", "validation_loss")
"""Columns of the loss-curve table: mean squared error per epoch of Algorithm 3, every fit."""


def fit_nnrt(
    data_dir: str | Path,
    *,
    action: str,
    max_depth: int = 4,
    lambdas: Sequence[float] = DEFAULT_LAMBDAS,
    seed: int = 0,
    quiet: bool = False,
    n_inits: int = 50,
    routing_steps: int = 200,
    max_epochs: int = 100,
) -> dict[str, pd.DataFrame]:
    """Fit, choose and write the NNRTs of `action` (one of ACTION_COLUMNS, or "all").

    Returns the metrics table (METRIC_COLUMNS) of each action. Arguments and the dataset are
    checked before anything is written; problems raise DockxaiError.
    """
    actions = _check_arguments(action, max_depth, lambdas, n_inits, routing_steps, max_epochs)
    episodes = load_episodes(data_dir)
    data = {name: ActionSplits.of(episodes, name) for name in actions}
    settings = {"max_depth": max_depth, "lambdas": list(lambdas), "n_inits": n_inits,
                "routing_steps": routing_steps, "max_epochs": max_epochs}
    data_dir = Path(data_dir)
    tables = {}
    with progress_bar(quiet=quiet) as progress:
        task = progress.add_task("fit-nnrt", total=len(actions) * max_depth * len(lambdas), status="")
        for name in actions:
            fits = []
            for depth in range(1, max_depth + 1):
                for regression_lambda in lambdas:
                    progress.update(task, status=f"{name} depth {depth} lambda {regression_lambda:g}")
                    fits.append(_fit_one(data[name], name, depth, regression_lambda, settings, seed))
                    progress.update(task, advance=1)
            tables[name] = _write_results(data_dir, name, fits, settings, seed)
    return tables


def _check_arguments(action: str, max_depth: int, lambdas: Sequence[float], n_inits: int, routing_steps: int,
                     max_epochs: int) -> tuple[str, ...]:
    actions = check_action(action)
    if not 1 <= max_depth <= MAX_DEPTH:
        raise DockxaiError(f"--max-depth must be between 1 and {MAX_DEPTH}, got {max_depth} (an NNRT of depth D has "
                           f"2^D leaves whose coefficients are annealed jointly, at a cost growing as 4^D)")
    check_lambdas(lambdas, LAMBDAS_EXAMPLE)
    for option, value, low in (("--inits", n_inits, 1), ("--routing-steps", routing_steps, 0),
                               ("--max-epochs", max_epochs, 0)):
        if value < low:
            raise DockxaiError(f"{option} must be at least {low}, got {value}")
    return actions


def _fit_one(splits: ActionSplits, action: str, depth: int, regression_lambda: float, settings: dict[str, Any],
             seed: int) -> tuple[dict[str, Any], NNRTRegressor]:
    model = NNRTRegressor(
        max_depth=depth,
        regression_lambda=regression_lambda,
        n_inits=settings["n_inits"],
        routing_steps=settings["routing_steps"],
        max_epochs=settings["max_epochs"],
        random_state=seed,
    )
    started = time.perf_counter()
    model.fit(*splits.train, *splits.validation)
    seconds = time.perf_counter() - started
    row = {
        "action": action, "depth": depth, "regression_lambda": regression_lambda,
        **split_scores("validation", model, *splits.validation), **split_scores("test", model, *splits.test),
        "fit_seconds": seconds, "epochs": model.n_iter_,
    }
    return row, model


def _loss_curves(fits: list[tuple[dict[str, Any], NNRTRegressor]]) -> pd.DataFrame:
    frames = [
        pd.DataFrame({
            "depth": row["depth"],
            "regression_lambda": row["regression_lambda"],
            "epoch": range(len(model.loss_curve_["train"])),
            "train_loss": model.loss_curve_["train"],
            "validation_loss": model.loss_curve_["validation"],
        })
        for row, model in fits
    ]
    return pd.concat(frames, ignore_index=True)[list(LOSS_COLUMNS)]


def _write_results(data_dir: Path, action: str, fits: list[tuple[dict[str, Any], NNRTRegressor]],
                   settings: dict[str, Any], seed: int) -> pd.DataFrame:
    """Save the best tree of each depth (by validation R^2), the metrics and the loss curves."""
    table = save_best_per_depth(data_dir, "fit-nnrt", "nnrt", action, fits, METRIC_COLUMNS, settings, seed)
    record = provenance("fit-nnrt", parameters={**settings, "action": action}, seed=seed, inputs=[episodes_path(data_dir)])
    write_table(_loss_curves(fits), data_dir / "metrics" / f"nnrt_{action}_loss.parquet", record)
    write_table(table, data_dir / "metrics" / f"nnrt_{action}.parquet", record)
    return table
