"""The docking simulator as a DAgger environment: starts from a learning phase, batched rollouts."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from dockxai import ACTION_COLUMNS, POSE_COLUMNS, STATE_COLUMNS
from dockxai.distillation.criticality import CriticalityConfig, episode_criticality, proximity
from dockxai.simulation.phases import StartRegion, start_region
from dockxai.simulation.rollout import Controller, Rollout, rollout

if TYPE_CHECKING:
    from dockxai.falsification.region import SearchRegion

Starts = tuple[np.ndarray, np.ndarray, np.ndarray]
"""(eta (n, 3), nu (n, 3), target (n, 3)) as `StartRegion.sample` draws them."""

FAILURE_JITTER = 0.02
"""Standard deviation of the step that moves each failure start drawn for DAgger (unit-cube units of
the phase's box: in LP4 about 16 m along the quay, 8 m off it, 0.03 rad and 0.02 m/s)."""


@dataclass(frozen=True)
class DockingEnvironment:
    """Episodes of the docking simulator from the start region of one learning phase."""

    region: StartRegion = field(default_factory=lambda: start_region("LP4"))
    phase: str = "LP4"
    """The learning phase whose box the failure search (`failure_starts`) searches; `region` is its start region."""
    failure: str = "any"
    """What the failure search counts as failing: any (a collision, or not docked at the end) or collision."""
    per_batch: bool = False
    """`failure_starts` is given a maker of one controller per batch (`n -> controller`) instead of a controller."""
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

    def join(self, parts: list[Starts]) -> Starts:
        """Several sets of starts as one, in order."""
        return tuple(np.concatenate([part[k] for part in parts]) for k in range(3))

    def starts_of(self, first: pd.DataFrame) -> Starts:
        """The starts of episodes read back from their first rows (t = 0, as `labelled_episodes` writes
        them: the pose and the body velocities u, v, r), towards the region's target."""
        eta = first[list(self.pose_columns)].to_numpy(dtype=float)
        nu = first[["u", "v", "r"]].to_numpy(dtype=float)
        return eta, nu, np.tile(self.region.target(), (len(first), 1))

    def failure_starts(self, controller: Controller | Callable[[int], Controller], rng: np.random.Generator, n: int,
                       seconds: int, budget: int) -> tuple[Starts, dict[str, int]]:
        """n starts where `controller` fails (a controller, or with `per_batch` a maker of one per
        batch of n vessels), or comes nearest to failing: a falsification search
        (`dockxai.falsification.falsify`, `budget` rollouts of `seconds` s over the phase's box)
        finds failing starts; the n are drawn among them, each moved by a normal step of
        `FAILURE_JITTER` unit-cube units (kept when still a start of the phase). Without a failure,
        the lowest-scoring tenth of the searched starts stand in. Also returns what the search
        found (rollouts, failures, basins)."""
        from dockxai.falsification.region import search_region
        from dockxai.falsification.sailing import ControllerSailor
        from dockxai.falsification.score import RobustnessScore
        from dockxai.falsification.search import SearchSettings, falsify

        box = search_region(self.phase)
        make = controller if self.per_batch else (lambda _: controller)
        sailor = ControllerSailor(make, seconds, RobustnessScore(tuple(box.target), failure=self.failure))
        settings = SearchSettings(budget=budget, design=min(SearchSettings.design, max(1, budget // 2)),
                                  seed=int(rng.integers(2**31)))
        result = falsify(sailor, box, settings)
        rows = result.rows
        failing = rows["failed"].to_numpy(bool)
        pool = result.points[failing] if failing.any() else \
            result.points[np.argsort(rows["score"].to_numpy(float), kind="stable")[: max(1, len(rows) // 10)]]
        return starts_near(pool, box, rng, n), {"rollouts": len(rows), "failures": int(failing.sum()),
                                                "basins": result.basins}

    def weigh(self, kind: str, rows: pd.DataFrame, expert: Controller, rng: np.random.Generator) -> np.ndarray:
        """Raw importance of each row: "criticality" (rollout estimate) or "proximity" (d_obs)."""
        if kind == "criticality":
            return episode_criticality(expert, rows, self.region.target(), rng, self.criticality)
        if kind == "proximity":
            return proximity(rows["d_obs"].to_numpy(dtype=float))
        raise ValueError(f"unknown weighting '{kind}'; valid: criticality, proximity")


def starts_near(pool: np.ndarray, box: SearchRegion, rng: np.random.Generator, n: int) -> Starts:
    """n starts drawn with replacement from the unit-cube points `pool` of the search region `box`,
    each moved by a normal step of `FAILURE_JITTER` (kept where it stays a start of the phase)."""
    chosen = pool[rng.integers(len(pool), size=n)]
    moved = chosen + rng.normal(0.0, FAILURE_JITTER, size=chosen.shape)
    return box.starts(np.where(box.feasible(moved)[:, None], moved, chosen))
