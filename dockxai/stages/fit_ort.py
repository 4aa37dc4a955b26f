"""`dockxai fit-ort`: one optimal regression tree per depth for an action, and the search log.

For every depth 1..max_depth and every lasso weight, an OptimalTreeRegressor is fit on the
training split with cp tuned on the validation split; the tree with the best validation R^2 of
each depth is written to `models/ort/<action>/depth_<d>.json` (raw units: splits read in metres,
m/s and radians), and every fit is logged to `metrics/ort_<action>.parquet` (the thesis'
Figure 4.8 and Tables 4.4-4.8 come from it). `--episodes-table until-docked` fits on the episodes
of `collect --until-docked` instead, into the model kind `ort-untildocked` and its own log
`metrics/ort-untildocked_<action>.parquet`: plain imitation on the thesis' dataset heuristic.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import pandas as pd

from dockxai.errors import DockxaiError
from dockxai.layout import EPISODES_TABLES, ORT_KINDS, DataDir
from dockxai.progress import progress_bar
from dockxai.stages._config import at_least, between, check_penalties, one_of
from dockxai.stages._fitting import ActionSplits, check_action, save_best_per_depth, split_scores
from dockxai.stages._output import Output, ResultTable
from dockxai.storage import provenance

DEPTH_LIMIT = 20
"""Deepest tree `fit-ort` accepts."""


@dataclass(frozen=True)
class Config:
    """The ORT search of one action (or all five)."""

    action: str = "f3"
    """Action to imitate: f1 f2 f3 a1 a2, or all."""
    max_depth: int = 10
    """Fit one tree for every depth 1..max-depth (at most 20)."""
    lambdas: tuple[float, ...] = (1e-5, 1e-4, 5e-3, 1e-3)
    """Lasso weights tried at every depth (comma list; thesis Table 3.4)."""
    restarts: int = 4
    """Local-search restarts per fit."""
    jobs: int = -1
    """Fits run in parallel over this many processes; -1: all cores. The files do not depend on it."""
    min_samples_leaf: int = 20
    """Fewest training samples in a leaf."""
    max_bins: int = 64
    """Candidate thresholds per state."""
    seed: int = 0
    """Seed of the local search."""
    episodes_table: str = "episodes"
    """Fit on `episodes` (collect) or `until-docked` (collect --until-docked; writes the model kind ort-untildocked)."""

    def __post_init__(self) -> None:
        check_action(self.action)
        one_of("episodes_table", self.episodes_table, tuple(EPISODES_TABLES))
        between("max_depth", self.max_depth, 1, DEPTH_LIMIT)
        check_penalties("lambdas", self.lambdas)
        at_least("restarts", self.restarts, 1)
        if self.jobs != -1 and self.jobs < 1:
            raise DockxaiError(f"--jobs must be -1 (all cores) or at least 1, got {self.jobs}")
        at_least("min_samples_leaf", self.min_samples_leaf, 1)
        at_least("max_bins", self.max_bins, 2)

    @property
    def actions(self) -> tuple[str, ...]:
        return check_action(self.action)

    @property
    def kind(self) -> str:
        """The model kind written: `ort`, or `ort-untildocked` for the until-docked episodes."""
        return ORT_KINDS[self.episodes_table]

    def settings(self) -> dict[str, Any]:
        """What the provenance of every file records (the action is added per file)."""
        settings = {"max_depth": self.max_depth, "lambdas": list(self.lambdas), "restarts": self.restarts,
                    "min_samples_leaf": self.min_samples_leaf, "max_bins": self.max_bins}
        return settings if self.episodes_table == "episodes" else {**settings, "episodes_table": self.episodes_table}


@dataclass(frozen=True)
class Summary:
    """The search log of each action (the columns of `TABLES["ort_log"]`)."""

    logs: dict[str, pd.DataFrame]
    kind: str = "ort"

    def output(self) -> Output:
        tables: Output = []
        for name, log in self.logs.items():
            rows = tuple(
                (str(row.depth), f"{row.regression_lambda:g}", f"{row.cp:.3g}", str(row.n_leaves),
                 f"{row.validation_r2:.4f}", f"{row.test_mae:.4f}", f"{row.test_mse:.4f}", f"{row.test_r2:.4f}",
                 f"{log.loc[log['depth'] == row.depth, 'fit_seconds'].sum():.1f}")
                for row in log[log["chosen"]].itertuples(index=False))
            tables.append(ResultTable(f"{self.kind.upper()} {name}: best tree per depth (by validation R^2)",
                                      ("depth", "lambda", "cp", "leaves", "validation R^2", "test MAE", "test MSE",
                                       "test R^2", "fit s"), rows, labels=0))
        return tables


def run(config: Config, data: DataDir, *, quiet: bool = False) -> Summary:
    """Fit, choose and write the ORTs of `config.action`.

    The dataset is checked before anything is written; problems raise DockxaiError.
    """
    episodes = data.episodes_table(config.episodes_table).read()
    splits = {name: ActionSplits.of(episodes, name) for name in config.actions}
    logs = {}
    with progress_bar(quiet=quiet) as progress:
        task = progress.add_task("fit-ort", total=len(splits) * config.max_depth * len(config.lambdas), status="")
        for name, action_splits in splits.items():
            fits = _fit_all(action_splits, name, config, progress, task)
            logs[name] = _write_results(data, name, fits, config)
    return Summary(logs, config.kind)


def _fit_all(splits: ActionSplits, action: str, config: Config, progress: Any, task: Any) -> list[tuple[dict[str, Any], Any]]:
    """Every (depth, lambda) fit of one action, deepest first so that parallel workers stay busy."""
    from joblib import Parallel, delayed

    configurations = [(depth, value) for depth in range(config.max_depth, 0, -1) for value in config.lambdas]
    fits = []
    jobs_iterator = Parallel(n_jobs=config.jobs, return_as="generator_unordered")(
        delayed(_fit_one)(splits, action, depth, value, config) for depth, value in configurations
    )
    for row, model in jobs_iterator:
        fits.append((row, model))
        progress.update(task, advance=1, status=f"{action} depth {row['depth']} lambda {row['regression_lambda']:g}")
    return sorted(fits, key=lambda fit: (fit[0]["depth"], config.lambdas.index(fit[0]["regression_lambda"])))


def _fit_one(splits: ActionSplits, action: str, depth: int, regression_lambda: float,
             config: Config) -> tuple[dict[str, Any], Any]:
    from dockxai.trees.ort import OptimalTreeRegressor

    model = OptimalTreeRegressor(
        max_depth=depth,
        min_samples_leaf=config.min_samples_leaf,
        cp="auto",
        regression_lambda=regression_lambda,
        n_restarts=config.restarts,
        max_bins=config.max_bins,
        random_state=config.seed,
    )
    started = time.perf_counter()
    model.fit(*splits.train, *splits.validation)
    seconds = time.perf_counter() - started
    row = {
        "action": action, "depth": depth, "regression_lambda": regression_lambda, "cp": model.cp_,
        "restarts": config.restarts, "n_leaves": model.tree_.n_leaves, "training_objective": model.objective_,
        **split_scores("validation", model, *splits.validation), **split_scores("test", model, *splits.test),
        "fit_seconds": seconds,
    }
    return row, model


def _write_results(data: DataDir, action: str, fits: list[tuple[dict[str, Any], Any]], config: Config) -> pd.DataFrame:
    """Save the best tree of each depth (by validation R^2) and the search log; returns the log."""
    log_file = data.model_log(config.kind, action)
    inputs = [data.episodes_table(config.episodes_table).path]
    log = save_best_per_depth(data, "fit-ort", config.kind, action, fits, list(log_file.spec.schema), config.settings(),
                              config.seed, inputs=inputs)
    log_file.write(log, provenance("fit-ort", parameters={**config.settings(), "action": action}, seed=config.seed,
                                   inputs=inputs))
    return log
