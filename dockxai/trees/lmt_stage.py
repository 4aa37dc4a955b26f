"""`dockxai fit-lmt`: grow one Linear Model Tree for all five actions on the training episodes.

Reads `<data_dir>/episodes.parquet`, fits on the train split (z-normalization inside the model),
writes the model to `<data_dir>/models/lmt.json` and its validation and test metrics to
`<data_dir>/metrics/lmt.parquet`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from dockxai import ACTION_COLUMNS, STATE_COLUMNS
from dockxai.dataset import episodes_path, load_episodes, split_arrays
from dockxai.errors import DockxaiError
from dockxai.evaluation.metrics import regression_scores
from dockxai.progress import progress_bar
from dockxai.storage import provenance, write_table
from dockxai.trees.export import save_model
from dockxai.trees.lmt import LinearModelTreeRegressor

MODEL_FILE = Path("models") / "lmt.json"
METRICS_FILE = Path("metrics") / "lmt.parquet"
EVALUATION_SPLITS = ("validation", "test")


@dataclass(frozen=True)
class LmtSummary:
    """What `fit_lmt` wrote and how well the tree fits."""

    model_path: Path
    metrics_path: Path
    n_leaves: int
    max_depth: int
    fit_seconds: float
    metrics: pd.DataFrame  # the rows written to metrics_path


def fit_lmt(
    data_dir: str | Path,
    *,
    seed: int = 0,
    quiet: bool = False,
    max_leaves: int = 681,
    min_samples_leaf: int = 50,
    n_thresholds: int | None = 32,
    max_bins: int = 255,
    max_depth: int | None = None,
    ridge: float = 1e-2,
) -> LmtSummary:
    """Fit the LMT on the train split and write the model and its metrics into `data_dir`."""
    data_dir = Path(data_dir)
    parameters = dict(max_leaves=max_leaves, min_samples_leaf=min_samples_leaf, n_thresholds=n_thresholds,
                      max_bins=max_bins, max_depth=max_depth, ridge=ridge)
    model = LinearModelTreeRegressor(**parameters, standardize=True, random_state=seed)
    episodes = load_episodes(data_dir)
    X_train, Y_train = _frames(*split_arrays(episodes, "train"))
    evaluation = {split: _frames(*split_arrays(episodes, split)) for split in EVALUATION_SPLITS}

    start = time.perf_counter()
    with progress_bar(quiet=quiet) as progress:
        task = progress.add_task("growing LMT", total=max_leaves, status="leaves")
        try:
            model.fit(X_train, Y_train, progress=lambda n_leaves: progress.update(task, completed=n_leaves))
        except ValueError as error:
            raise DockxaiError(f"fit-lmt: {error}; fix the option or the dataset and rerun") from None
        progress.update(task, completed=model.tree_.n_leaves, total=model.tree_.n_leaves)
    fit_seconds = time.perf_counter() - start

    record = provenance("fit-lmt", parameters=parameters, seed=seed, inputs=[episodes_path(data_dir)])
    model_path = save_model(model, data_dir / MODEL_FILE, provenance=record)
    metrics = pd.concat(
        [_metrics(Y, model.predict(X), split) for split, (X, Y) in evaluation.items()], ignore_index=True
    ).assign(model="lmt", n_leaves=model.tree_.n_leaves, max_depth=model.tree_.max_depth, fit_seconds=fit_seconds)
    metrics = metrics[["model", "action", "split", "mae", "mse", "r2", "n_leaves", "max_depth", "fit_seconds"]]
    metrics_path = write_table(metrics, data_dir / METRICS_FILE, record)
    return LmtSummary(model_path, metrics_path, model.tree_.n_leaves, model.tree_.max_depth, fit_seconds, metrics)


def _frames(X: np.ndarray, Y: np.ndarray) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Named frames, so the model records the state and action names it was fitted on."""
    return pd.DataFrame(X, columns=list(STATE_COLUMNS)), pd.DataFrame(Y, columns=list(ACTION_COLUMNS))


def _metrics(Y: pd.DataFrame, prediction: np.ndarray, split: str) -> pd.DataFrame:
    """MAE, MSE and R^2 per action, and pooled over all actions ("all", see `regression_scores`)."""
    truth = Y.to_numpy()
    rows = [{"action": action, "split": split, **regression_scores(truth[:, k], prediction[:, k])}
            for k, action in enumerate(Y.columns)]
    rows.append({"action": "all", "split": split, **regression_scores(truth, prediction)})
    return pd.DataFrame(rows)
