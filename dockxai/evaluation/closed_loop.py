"""Closed loop: configurations of trees and agent sailing the same starts, and the depth choice.

Every configuration (the agent alone; a model replacing the action(s) it was fitted for) sails
the same starts, batched in one rollout, so that the comparison is paired. The chosen ORT depth
of an action is the one with the lowest single-action collision rate, ties going to the
shallower tree (thesis Table 4.9).
"""

from __future__ import annotations

import fnmatch
from collections.abc import Sequence

import numpy as np
import pandas as pd

from dockxai import ACTION_COLUMNS
from dockxai.agent.policy import AgentFile
from dockxai.evaluation.metrics import rate_summary
from dockxai.evaluation.models import Configuration, GroupedController, ModelLibrary
from dockxai.layout import MODEL_KINDS
from dockxai.progress import progress_bar
from dockxai.simulation.rollout import rollout

FIVE_ORTS = "ort:all:chosen"
"""The configuration of the five chosen ORTs driving every action."""

CLOSED_LOOP_COLUMNS = (
    "configuration", "kind", "replaced", "depth", "episodes", "collisions", "collision_rate", "collision_low",
    "collision_high", "docked_rate", "docked_low", "docked_high", "mean_time_to_dock", "least_d_obs", "mean_least_d_obs",
)
"""Columns of `closed_loop`'s table, one row per configuration."""


def single_configurations(library: ModelLibrary) -> list[Configuration]:
    """The agent alone, then each model replacing the action(s) it was fitted for: a model of all
    five actions (the LMT) replaces each action alone and then all five."""
    configurations = [Configuration("agent")]
    for ref in library.refs:
        if MODEL_KINDS[ref.kind].per_action:
            configurations.append(Configuration(ref.label, {ref.action: library.get(ref.kind, ref.action, ref.depth)}))
        else:
            configurations += [Configuration(f"{ref.kind}:{a}", {a: library.get(ref.kind, a)}) for a in ACTION_COLUMNS]
            configurations.append(Configuration(f"{ref.kind}:all", {a: library.get(ref.kind, a) for a in ACTION_COLUMNS}))
    return configurations


def matching(configurations: list[Configuration], patterns: Sequence[str]) -> list[Configuration]:
    """The configurations whose name matches one of the shell patterns (all when there are none)."""
    if not patterns:
        return configurations
    return [c for c in configurations if any(fnmatch.fnmatchcase(c.name, pattern) for pattern in patterns)]


def closed_loop(agent: AgentFile, configurations: list[Configuration], eta: np.ndarray, nu: np.ndarray,
                target: np.ndarray, seconds: int, *, quiet: bool, description: str) -> pd.DataFrame:
    """Run every configuration on the same starts in one batched rollout; one row per configuration
    (CLOSED_LOOP_COLUMNS). Starts are eta, nu (N, 3) towards target (N, 3), for `seconds`."""
    if not configurations:
        return pd.DataFrame(columns=list(CLOSED_LOOP_COLUMNS))
    episodes = len(eta)
    controller = GroupedController(agent.policy.act, configurations, episodes)
    repeat = len(configurations)
    with progress_bar(quiet=quiet) as bar:
        task = bar.add_task(description, total=seconds, status=f"{repeat} configurations x {episodes} episodes")
        result = rollout(controller, np.tile(eta, (repeat, 1)), np.tile(nu, (repeat, 1)), np.tile(target, (repeat, 1)),
                         seconds, record=False, on_step=lambda k: bar.update(task, completed=k))
    rows = []
    for g, configuration in enumerate(configurations):
        group = slice(g * episodes, (g + 1) * episodes)
        collided, docked = rate_summary(result.collided[group]), rate_summary(result.docked[group])
        kinds = sorted({m.ref.kind for m in configuration.models.values()}) or ["agent"]
        depths = sorted({m.ref.depth for m in configuration.models.values() if m.ref.depth is not None})
        rows.append({
            "configuration": configuration.name, "kind": "+".join(kinds), "replaced": configuration.replaced,
            "depth": depths[0] if len(depths) == 1 else -1, "episodes": episodes,
            "collisions": int(result.collided[group].sum()),
            "collision_rate": collided["rate"], "collision_low": collided["low"], "collision_high": collided["high"],
            "docked_rate": docked["rate"], "docked_low": docked["low"], "docked_high": docked["high"],
            "mean_time_to_dock": float(np.nanmean(result.time_to_dock[group])) if result.docked[group].any() else np.nan,
            "least_d_obs": float(result.least_d_obs[group].min()),
            "mean_least_d_obs": float(result.least_d_obs[group].mean()),
        })
    return pd.DataFrame(rows, columns=list(CLOSED_LOOP_COLUMNS))


def choose_depths(results: pd.DataFrame, library: ModelLibrary) -> pd.DataFrame:
    """Per action, the ORT depth with the lowest single-action collision rate (ties: shallower)."""
    rows = []
    for action in ACTION_COLUMNS:
        mine = results[results["configuration"].str.fullmatch(f"ort:{action}:\\d+")]
        if mine.empty:
            continue
        best = mine.sort_values(["collision_rate", "depth"]).iloc[0]
        rows.append({"action": action, "depth": int(best["depth"]), "collision_rate": float(best["collision_rate"]),
                     "fitted_depths": ",".join(map(str, library.available("ort", action)))})
    return pd.DataFrame(rows, columns=["action", "depth", "collision_rate", "fitted_depths"])


def five_orts(library: ModelLibrary, chosen: pd.DataFrame) -> Configuration | None:
    """The five chosen ORTs driving every action, or None unless every action has a chosen depth."""
    if len(chosen) != len(ACTION_COLUMNS):
        return None
    depths = dict(zip(chosen["action"], chosen["depth"]))
    return Configuration(FIVE_ORTS, {a: library.get("ort", a, int(depths[a])) for a in ACTION_COLUMNS})
