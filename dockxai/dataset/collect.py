"""`dockxai collect`: record the agent's deterministic actions over random starts, batched.

Each episode starts from the learning phase's start region and runs for `seconds` at 1 Hz, or
until the hull touches land. A row holds what the agent observed at second t (raw states) and
the action it answered (normalized); the state of a collision has no action and no row.
Whole episodes are split into train / validation / test.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from dockxai import ACTION_COLUMNS, POSE_COLUMNS, STATE_COLUMNS
from dockxai.agent.policy import AgentFile
from dockxai.dataset import SPLITS, episodes_path
from dockxai.errors import DockxaiError
from dockxai.progress import progress_bar
from dockxai.simulation.phases import start_region
from dockxai.simulation.rollout import Rollout, rollout
from dockxai.storage import provenance, read_provenance, write_table


@dataclass(frozen=True)
class CollectConfig:
    """What a dataset is made of; every field is recorded in the file's provenance."""

    episodes: int = 500
    """Number of episodes."""
    seconds: int = 500
    """Episode length at 1 Hz (s)."""
    phase: str = "LP4"
    """Learning phase whose start region gives the starts."""
    split: tuple[float, float, float] = (80.0, 5.0, 15.0)
    """Percentages of whole episodes in train / validation / test."""
    seed: int = 0
    """Seed of the starts and of the split."""


def parse_split(text: str) -> tuple[float, float, float]:
    """'80/5/15' (or '80,5,15', or fractions '0.8/0.05/0.15') -> percentages summing to 100."""
    parts = text.replace(",", "/").split("/")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3 or any(v < 0 for v in values) or not np.isfinite(values).all():
        raise DockxaiError(f"--split '{text}' is not three non-negative numbers train/validation/test, e.g. 80/5/15")
    total = sum(values)
    if total <= 0:
        raise DockxaiError(f"--split '{text}' sums to zero; give e.g. 80/5/15")
    return tuple(100.0 * v / total for v in values)


def check_config(config: CollectConfig) -> None:
    if config.episodes < 1:
        raise DockxaiError(f"--episodes must be at least 1, got {config.episodes}")
    if config.seconds < 1:
        raise DockxaiError(f"--seconds must be at least 1, got {config.seconds}")
    try:
        start_region(config.phase)
    except ValueError as error:
        raise DockxaiError(str(error)) from None


def assign_splits(n_episodes: int, split: tuple[float, float, float], rng: np.random.Generator) -> np.ndarray:
    """Split label of each episode: a seeded shuffle cut at the cumulative percentages."""
    order = rng.permutation(n_episodes)
    counts = np.floor(np.array(split[:2]) / 100.0 * n_episodes + 0.5).astype(int)
    labels = np.empty(n_episodes, dtype=object)
    labels[order[: counts[0]]] = SPLITS[0]
    labels[order[counts[0] : counts[0] + counts[1]]] = SPLITS[1]
    labels[order[counts[0] + counts[1] :]] = SPLITS[2]
    return labels


def episodes_frame(result: Rollout, splits: np.ndarray) -> pd.DataFrame:
    """The rows of every episode: the states in which the agent acted and its actions."""
    steps = result.actions.shape[0]
    acted = result.alive[:steps]  # (T, N): a vessel acts in every state before its collision
    second, vessel = np.nonzero(acted)
    order = np.lexsort((second, vessel))
    second, vessel = second[order], vessel[order]
    frame = pd.DataFrame({"episode": vessel.astype(np.int64), "t": second.astype(np.int64),
                          "split": pd.Series(splits[vessel], dtype=str)})
    for j, name in enumerate(POSE_COLUMNS):
        frame[name] = result.poses[second, vessel, j]
    for j, name in enumerate(STATE_COLUMNS):
        frame[name] = result.states[second, vessel, j]
    for j, name in enumerate(ACTION_COLUMNS):
        frame[name] = result.actions[second, vessel, j]
    frame["collided"] = result.collided[vessel]
    frame["docked"] = result.docked[vessel]
    return frame


def existing_matches(path: Path, parameters: dict, agent_hash: str) -> bool:
    """True when `path` holds a dataset of the same parameters and agent; DockxaiError when it differs."""
    record = read_provenance(path)
    previous = record.get("parameters", {})
    for name, value in {**parameters, "agent_sha256": agent_hash}.items():
        if previous.get(name) != value:
            raise DockxaiError(
                f"{path} exists with {name}={previous.get(name)!r} (now {value!r}); pass --force to overwrite it"
            )
    return True


def collect(agent: AgentFile, config: CollectConfig, data_dir: Path, *, force: bool = False, quiet: bool = False) -> tuple[Path, pd.DataFrame, bool]:
    """Write (or reuse) the episodes table; returns (path, summary table, reused)."""
    check_config(config)
    path = episodes_path(data_dir)
    parameters = {**asdict(config), "split": list(config.split)}
    if path.exists() and not force and existing_matches(path, parameters, agent.sha256):
        return path, summary_table(pd.read_parquet(path)), True
    rng = np.random.default_rng(config.seed)
    eta, nu, target = start_region(config.phase).sample(rng, config.episodes)
    splits = assign_splits(config.episodes, config.split, rng)
    with progress_bar(quiet=quiet) as bar:
        task = bar.add_task(f"collecting {config.episodes} episodes", total=config.seconds, status="")
        result = rollout(agent.policy.act, eta, nu, target, config.seconds, on_step=lambda k: bar.update(task, completed=k))
    frame = episodes_frame(result, splits)
    counts = {split: int((frame["split"] == split).sum()) for split in SPLITS}
    record = provenance("collect", parameters={**parameters, "agent_sha256": agent.sha256}, seed=config.seed,
                        inputs=[agent.path] if agent.path else [])
    record["samples_per_split"] = counts
    write_table(frame, path, record)
    return path, summary_table(frame), False


def summary_table(frame: pd.DataFrame) -> pd.DataFrame:
    """Samples, episodes, collisions and docked episodes per split."""
    episodes = frame.groupby("episode").first()
    rows = []
    for split in SPLITS:
        mine = episodes[episodes["split"] == split]
        rows.append({"split": split, "samples": int((frame["split"] == split).sum()), "episodes": len(mine),
                     "collided": int(mine["collided"].sum()), "docked": int(mine["docked"].sum())})
    total = {"split": "all", "samples": len(frame), "episodes": len(episodes),
             "collided": int(episodes["collided"].sum()), "docked": int(episodes["docked"].sum())}
    table = pd.DataFrame(rows + [total])
    table["fraction"] = table["samples"] / max(1, len(frame))
    return table
