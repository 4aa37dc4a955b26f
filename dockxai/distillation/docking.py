"""The docking simulator as a DAgger environment: starts from a learning phase, batched rollouts."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from dockxai import ACTION_COLUMNS, POSE_COLUMNS, STATE_COLUMNS
from dockxai.distillation.criticality import CriticalityConfig, episode_criticality, proximity
from dockxai.simulation.phases import StartRegion, start_region
from dockxai.simulation.rollout import Controller, Rollout, rollout

Starts = tuple[np.ndarray, np.ndarray, np.ndarray]
"""(eta (n, 3), nu (n, 3), target (n, 3)) as `StartRegion.sample` draws them."""


@dataclass(frozen=True)
class DockingEnvironment:
    """Episodes of the docking simulator from the start region of one learning phase."""

    region: StartRegion = field(default_factory=lambda: start_region("LP4"))
    criticality: CriticalityConfig = field(default_factory=CriticalityConfig)
    state_columns: tuple[str, ...] = STATE_COLUMNS
    action_columns: tuple[str, ...] = ACTION_COLUMNS
    pose_columns: tuple[str, ...] = POSE_COLUMNS

    def sample_starts(self, rng: np.random.Generator, n: int) -> Starts:
        """n starts of the region."""
        return self.region.sample(rng, n)

    def rollout(self, controller: Controller, starts: Starts, seconds: int, *, record: bool = True,
                on_step: Callable[[int], None] | None = None) -> Rollout:
        """Drive every start for `seconds` s (see `dockxai.simulation.rollout.rollout`)."""
        eta, nu, target = starts
        return rollout(controller, eta, nu, target, seconds, record=record, on_step=on_step)

    def split(self, starts: Starts, size: int) -> list[Starts]:
        """The starts in consecutive chunks of at most `size`."""
        return [tuple(part[k:k + size] for part in starts) for k in range(0, len(starts[0]), size)]

    def weigh(self, kind: str, rows: pd.DataFrame, expert: Controller, rng: np.random.Generator) -> np.ndarray:
        """Raw importance of each row: "criticality" (rollout estimate) or "proximity" (d_obs)."""
        if kind == "criticality":
            return episode_criticality(expert, rows, self.region.target(), rng, self.criticality)
        if kind == "proximity":
            return proximity(rows["d_obs"].to_numpy(dtype=float))
        raise ValueError(f"unknown weighting '{kind}'; valid: criticality, proximity")
