"""What the per-depth tree stages (`fit-ort`, `fit-nnrt`) share: data splits of one action,
scores, and choosing and saving the best tree of each depth."""

from __future__ import annotations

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


def save_best_per_depth(
    data: DataDir, stage: str, kind: str, action: str, fits: list[tuple[dict[str, Any], Any]],
    columns: Sequence[str], settings: dict[str, Any], seed: int, inputs: Sequence[Path] | None = None,
) -> pd.DataFrame:
    """Mark the best fit of each depth (by validation R^2) as `chosen`, save those models where
    `data.model(kind, action, depth)` names them, and return the table of every fit. The models'
    provenance hashes `inputs` (default: the episodes table)."""
    from dockxai.trees.export import save_model

    table = pd.DataFrame([row for row, _ in fits], columns=[c for c in columns if c != "chosen"])
    best = table.groupby("depth")["validation_r2"].idxmax()
    table["chosen"] = table.index.isin(best.to_numpy())
    for index in best:
        row, model = fits[index]
        chosen = {key: row[key] for key in ("depth", "regression_lambda", "cp") if key in row}
        record = provenance(stage, parameters={**settings, "action": action, **chosen}, seed=seed,
                            inputs=[data.episodes.path] if inputs is None else inputs)
        path = data.model(kind, action, row["depth"])
        data.create(path.parent)
        save_model(model, path, provenance=record)
    return table
