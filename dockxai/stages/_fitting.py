"""What the per-depth tree stages (`fit-ort`, `fit-nnrt`) share: data splits of one action,
scores, and choosing and saving the best tree of each depth."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from dockxai import ACTION_COLUMNS, STATE_COLUMNS
from dockxai.dataset import split_arrays
from dockxai.errors import DockxaiError
from dockxai.layout import DataDir
from dockxai.storage import provenance


@dataclass(frozen=True)
class ActionSplits:
    """(states, action) of the training, validation and test splits, as named frames."""

    train: tuple[pd.DataFrame, pd.Series]
    validation: tuple[pd.DataFrame, pd.Series]
    test: tuple[pd.DataFrame, pd.Series]

    @classmethod
    def of(cls, episodes: pd.DataFrame, action: str) -> ActionSplits:
        def split(name: str) -> tuple[pd.DataFrame, pd.Series]:
            X, Y = split_arrays(episodes, name, (action,))
            return pd.DataFrame(X, columns=list(STATE_COLUMNS)), pd.Series(Y[:, 0], name=action)

        return cls(split("train"), split("validation"), split("test"))


def check_action(action: str) -> tuple[str, ...]:
    """The actions an `--action` value stands for (one action, or all five)."""
    if action != "all" and action not in ACTION_COLUMNS:
        raise DockxaiError(f"unknown --action '{action}'; choose one of {' '.join(ACTION_COLUMNS)} all")
    return ACTION_COLUMNS if action == "all" else (action,)


def split_scores(split: str, model: Any, X: pd.DataFrame, y: pd.Series) -> dict[str, float]:
    """`<split>_mae`, `<split>_mse`, `<split>_r2` of a fitted model."""
    from dockxai.evaluation.metrics import regression_scores

    return {f"{split}_{name}": value for name, value in regression_scores(y, model.predict(X)).items()}


def best_fit(rows: Sequence[dict[str, Any]]) -> int:
    """Index of the best fit (by validation R^2, the first of equals) among the fits of one depth."""
    return int(pd.Series([row["validation_r2"] for row in rows], dtype=float).idxmax())


def save_depth_model(
    data: DataDir, stage: str, kind: str, action: str, row: dict[str, Any], model: Any, settings: dict[str, Any],
    seed: int, inputs: Sequence[Path], search: Sequence[dict[str, Any]] | None = None,
) -> Path:
    """Save the chosen fit of a depth where `data.model(kind, action, depth)` names it. Its provenance
    records the settings, the chosen depth, lambda and cp, and (`search`) the log rows of every fit
    of its depth, from which a rerun rebuilds the log without refitting."""
    from dockxai.trees.export import save_model

    chosen = {key: row[key] for key in ("depth", "regression_lambda", "cp") if key in row}
    record = provenance(stage, parameters={**settings, "action": action, **chosen}, seed=seed, inputs=inputs)
    if search is not None:
        record["search"] = [{key: _plain(value) for key, value in fit.items()} for fit in search]
    path = data.model(kind, action, row["depth"])
    data.create(path.parent)
    return save_model(model, path, provenance=record)


def _plain(value: Any) -> Any:
    """A JSON value of a log cell: numpy scalars as Python numbers, NaN as None."""
    if hasattr(value, "item"):
        value = value.item()
    return None if isinstance(value, float) and math.isnan(value) else value


def save_best_per_depth(
    data: DataDir, stage: str, kind: str, action: str, fits: list[tuple[dict[str, Any], Any]],
    columns: Sequence[str], settings: dict[str, Any], seed: int, inputs: Sequence[Path] | None = None,
) -> pd.DataFrame:
    """Mark the best fit of each depth (by validation R^2) as `chosen`, save those models where
    `data.model(kind, action, depth)` names them, and return the table of every fit. The models'
    provenance hashes `inputs` (default: the episodes table)."""
    table = pd.DataFrame([row for row, _ in fits], columns=[c for c in columns if c != "chosen"])
    best = table.groupby("depth")["validation_r2"].idxmax()
    table["chosen"] = table.index.isin(best.to_numpy())
    for index in best:
        row, model = fits[index]
        save_depth_model(data, stage, kind, action, row, model, settings, seed,
                         [data.episodes.path] if inputs is None else inputs)
    return table
