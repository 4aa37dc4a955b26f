"""The episodes table that `dockxai collect` writes and every learner reads."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from dockxai import ACTION_COLUMNS, POSE_COLUMNS, STATE_COLUMNS
from dockxai.errors import DockxaiError
from dockxai.storage import read_table

EPISODES_FILE = "episodes.parquet"
SPLITS = ("train", "validation", "test")

EPISODES_SCHEMA: dict[str, str] = {
    "episode": "int",
    "t": "int",
    "split": "str",
    **{column: "float" for column in POSE_COLUMNS},
    **{column: "float" for column in STATE_COLUMNS},
    **{column: "float" for column in ACTION_COLUMNS},
    "collided": "bool",
}
"""Columns of the episodes table and their kinds: one row per second of an episode."""


def episodes_path(data_dir: str | Path) -> Path:
    """Where the episodes table lives in a data directory."""
    return Path(data_dir) / EPISODES_FILE


def load_episodes(data_dir: str | Path) -> pd.DataFrame:
    """Read and check the episodes table of a data directory."""
    return read_table(episodes_path(data_dir), EPISODES_SCHEMA, made_by="dockxai collect")


def split_arrays(
    episodes: pd.DataFrame, split: str, actions: tuple[str, ...] = ACTION_COLUMNS
) -> tuple[np.ndarray, np.ndarray]:
    """(X raw states (n, 9), Y normalized actions (n, len(actions))) of one split.

    Raises DockxaiError when the split is empty or the values are not finite.
    """
    if split not in SPLITS:
        raise ValueError(f"unknown split '{split}'; valid splits: {', '.join(SPLITS)}")
    rows = episodes[episodes["split"] == split]
    if rows.empty:
        raise DockxaiError(f"the episodes table has no '{split}' rows; rerun `dockxai collect` with a split that gives it episodes")
    X = rows[list(STATE_COLUMNS)].to_numpy(dtype=float)
    Y = rows[list(actions)].to_numpy(dtype=float)
    if not (np.isfinite(X).all() and np.isfinite(Y).all()):
        raise DockxaiError(f"the '{split}' split has NaN or inf values; rerun `dockxai collect --force`")
    return X, Y
